#!/bin/bash
# facetd and a real MQTT broker (SPEC §9, §10): a mosquitto started here on
# 127.0.0.1 (a free port, persistence in the test directory), facetd in
# replay mode. Three measurements -> three TOPIC/measurements messages,
# a retained TOPIC/state, `facet history` lists them also after a facetd
# restart; with the broker stopped a fourth measurement still succeeds and
# its message arrives once the broker is back; a full queue drops the
# oldest message and counts it; the last will marks a killed facetd offline.
set -u
. "$(dirname "$0")/daemon_lib.sh"

if ! command -v mosquitto >/dev/null && [ ! -x /usr/sbin/mosquitto ]; then
	echo "SKIP: no mosquitto broker (Debian package mosquitto)"; exit 77
fi
if ! command -v mosquitto_sub >/dev/null; then
	echo "SKIP: no mosquitto_sub (Debian package mosquitto-clients)"; exit 77
fi
MOSQ=$(command -v mosquitto || echo /usr/sbin/mosquitto)
PORT=$($PY -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
TOPIC=facet/t$$
mkdir -p "$T/mq"
printf 'listener %s 127.0.0.1\nallow_anonymous true\npersistence true\npersistence_location %s/\n' \
	"$PORT" "$T/mq" >"$T/mq/mosquitto.conf"
broker_start() {
	"$MOSQ" -c "$T/mq/mosquitto.conf" >>"$T/mq/broker.log" 2>&1 &
	bpid=$!
	pids+=("$bpid")
	for _ in $(seq 100); do
		mosquitto_pub -h 127.0.0.1 -p "$PORT" -t probe -m x 2>/dev/null && return 0
		sleep 0.05
	done
	echo "mosquitto did not start:"; cat "$T/mq/broker.log"; return 1
}
broker_stop() { kill -TERM "$bpid"; wait "$bpid" 2>/dev/null; }
# A subscriber with a persistent session (the broker keeps QoS 1 messages
# for it while it is away); each line "TOPIC PAYLOAD".
sub_start() { # outfile
	mosquitto_sub -h 127.0.0.1 -p "$PORT" -i "sub$$" -c -q 1 -t "$TOPIC/measurements" -v >>"$1" 2>/dev/null &
	spid=$!
	pids+=("$spid")
	sleep 0.3
}
count_msgs() { grep -c "^$TOPIC/measurements " "$1" 2>/dev/null; }
wait_msgs() { # file n [tries of 0.1 s]
	for _ in $(seq "${3:-100}"); do [ "$(count_msgs "$1")" -ge "$2" ] && return 0; sleep 0.1; done
	return 1
}
retained_state() {
	mosquitto_sub -h 127.0.0.1 -p "$PORT" -t "$TOPIC/state" -C 1 -W 5 2>/dev/null
}
mqtt_status() { "$FACET" status --json --socket "$S" | jget "counters.mqtt.$1"; }
ids() { $PY -c 'import json,sys; print(*[m["id"] for m in json.load(sys.stdin)["measurements"]])'; }

gen a 64 48 6 || { echo "generator failed"; exit 1; }
S=$T/a/facetd.sock
conf a facet.conf "\n[mqtt]\nbroker = mqtt://127.0.0.1:$PORT\ntopic = $TOPIC\n"
sed -i 's/^save_frames = true/save_frames = false/' "$T/a/facet.conf"
broker_start || exit 1
sub_start "$T/mq/sub1.txt"
start a facet.conf || exit 1
apid=$dpid
wait_state "$S" idle
for _ in $(seq 100); do [ "$(mqtt_status connected)" = true ] && break; sleep 0.05; done
check "facetd connected to the broker" [ "$(mqtt_status connected)" = true ]

for s in S1 S2 S3; do "$FACET" measure --sample $s --socket "$S" >/dev/null; done
wait_msgs "$T/mq/sub1.txt" 3
check "three TOPIC/measurements messages ($(count_msgs "$T/mq/sub1.txt"))" [ "$(count_msgs "$T/mq/sub1.txt")" = 3 ]
m1=$(grep "^$TOPIC/measurements " "$T/mq/sub1.txt" | head -n 1 | cut -d' ' -f2-)
check "  the first: id 1, sample S1, done, counts, statistics and path" $PY -c '
import json, sys, os
m = json.loads(sys.argv[1])
assert m["id"] == 1 and m["sample"] == "S1" and m["state"] == "done", m
assert m["summary"]["pixels"] == 3072 and m["summary"]["fitted"] == 3072
assert abs(m["sigma_alpha_deg_median"] - 6) < 0.06 and m["started"] and m["finished"]
assert os.path.isdir(m["path"])' "$m1"
echo "     message size: $(printf '%s' "$m1" | wc -c) bytes"
st=$(retained_state)
check "retained TOPIC/state: idle, last measurement 3 ($st)" $PY -c '
import json, sys
s = json.loads(sys.argv[1]); assert s["state"] == "idle" and s["last"]["id"] == 3' "$st"
check "status counts 3 sent, 0 dropped" [ "$(mqtt_status sent)" = 3 -a "$(mqtt_status dropped)" = 0 ]
check "history --json lists the three" [ "$("$FACET" history --json --socket "$S" | ids)" = "3 2 1" ]

# --- facetd restart: the archive keeps them (and a smaller queue from now) ---
stop $apid
check "a clean stop leaves the retained state offline" [ "$(retained_state)" = '{"state":"offline"}' ]
sed -i "s|^topic = $TOPIC|topic = $TOPIC\nqueue = 2|" "$T/a/facet.conf"
start a facet.conf || exit 1
apid=$dpid
wait_state "$S" idle
check "after a facetd restart history still lists them" [ "$("$FACET" history --json --socket "$S" | ids)" = "3 2 1" ]
for _ in $(seq 100); do [ "$(mqtt_status connected)" = true ] && break; sleep 0.05; done

# --- broker down: the measurement does not wait for it --------------------------
broker_stop
kill "$spid" 2>/dev/null
t0=$(date +%s.%N)
"$FACET" measure --sample S4 --socket "$S" >/dev/null; rc=$?
dt=$($PY -c "import time; print(round(time.time() - $t0, 2))")
check "broker stopped: the fourth measurement succeeds (rc $rc, ${dt} s)" [ $rc -eq 0 ]
check "  its message is queued" [ "$(mqtt_status queued)" = 1 -a "$(mqtt_status connected)" = false ]
broker_start || exit 1
sub_start "$T/mq/sub2.txt"
wait_msgs "$T/mq/sub2.txt" 1 200
m4=$(grep "^$TOPIC/measurements " "$T/mq/sub2.txt" | head -n 1 | cut -d' ' -f2-)
check "broker back: the fourth message arrives ($(echo "$m4" | jget id))" [ "$(echo "$m4" | jget id)" = 4 ]
check "  queue drained, a reconnect counted" [ "$(mqtt_status queued)" = 0 -a "$(mqtt_status reconnects)" = 1 ]
check "history lists four" [ "$("$FACET" history --json --socket "$S" | ids)" = "4 3 2 1" ]

# --- a full queue drops the oldest message and says so ----------------------------
broker_stop
kill "$spid" 2>/dev/null
for s in S5 S6 S7; do "$FACET" measure --sample $s --socket "$S" >/dev/null; done
check "queue = 2, three measurements while the broker is away: 1 dropped, 2 queued" \
	[ "$(mqtt_status dropped)" = 1 -a "$(mqtt_status queued)" = 2 ]
broker_start || exit 1
sub_start "$T/mq/sub3.txt"
wait_msgs "$T/mq/sub3.txt" 2 200
got=$(grep "^$TOPIC/measurements " "$T/mq/sub3.txt" | cut -d' ' -f2- | $PY -c 'import json,sys; print(*[json.loads(l)["id"] for l in sys.stdin])')
check "  the two newest arrive, in order ($got)" [ "$got" = "6 7" ]

# --- last will: a facetd that dies is marked offline by the broker -----------------
for _ in $(seq 100); do [ "$(mqtt_status connected)" = true ] && break; sleep 0.05; done
check "retained state idle before the kill" $PY -c 'import json,sys; assert json.loads(sys.argv[1])["state"] == "idle"' "$(retained_state)"
kill -KILL $apid; wait $apid 2>/dev/null
for _ in $(seq 50); do [ "$(retained_state)" = '{"state":"offline"}' ] && break; sleep 0.1; done
check "facetd killed: the last will sets the retained state offline" [ "$(retained_state)" = '{"state":"offline"}' ]
kill "$spid" 2>/dev/null
broker_stop
finish
