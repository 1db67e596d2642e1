#!/bin/bash
# facetd end to end in replay mode, part 2: status latency during
# a fit, 100 concurrent clients, abort, SIGTERM during a measurement, camera
# fault with back-off and recovery, sd_notify traffic with a fake systemd.
set -u
. "$(dirname "$0")/daemon_lib.sh"

gen small 64 48 6 || { echo "generator failed"; exit 1; }
gen big 400 300 9 || { echo "generator failed"; exit 1; }
S=$T/small/facetd.sock
conf small keep.conf '\n'
sed -i 's/^save_frames = true/save_frames = false\nkeep_last = 3/' "$T/small/keep.conf"

# --- big set: status latency during the fit, concurrency, abort, SIGTERM ---
BS=$T/big/facetd.sock
conf big facet.conf '\n'
sed -i 's/^min_samples = 4/min_samples = 4\nthreads = 2/' "$T/big/facet.conf"
# A camera's frame period (20 ms, 20 frames): a measurement lasts long
# enough to be aborted or signalled while it records, however fast the fit.
sed -i 's|^device = frames$|device = frames?period_ms=20|' "$T/big/facet.conf"
start big facet.conf || exit 1
big_pid=$dpid
wait_state "$BS" idle
lat=$($H latency "$BS")
echo "     latency: $lat"
check "status during a fit: measured while fitting" [ "$(echo "$lat" | jget states.fitting.n)" != null ]
check "status worst latency $(echo "$lat" | jget max_ms) ms < 100 ms" \
	$PY -c "import sys; sys.exit(not float('$(echo "$lat" | jget max_ms)') < 100)"
check "  that measurement succeeded" [ "$(echo "$lat" | jget ok)" = true ]
c=$($H concurrent "$BS" 100)
echo "     concurrent: $c"
check "100 concurrent status clients during a measurement: all answered" [ "$(echo "$c" | jget answered)" = 100 ]

nres=$(ls "$T/big/results" | wc -l)
id=$("$FACET" measure --no-wait --json --sample AB --socket "$BS" | jget id)
sleep 0.1
"$FACET" status --json --socket "$BS" >"$T/big/st_during.json"
check "during a measurement the state is measuring/fitting" grep -qE '"state":"(measuring|fitting)"' "$T/big/st_during.json"
a=$("$FACET" abort --json --socket "$BS")
check "abort: accepted" [ "$(echo "$a" | jget aborted)" = true ]
for _ in $(seq 100); do
	[ "$("$FACET" status --json --socket "$BS" | jget last.id)" = "$id" ] && break; sleep 0.02
done
st=$("$FACET" status --json --socket "$BS")
check "abort: last result is aborted" [ "$(echo "$st" | jget last.aborted)" = true ]
check "abort: lights off (sim state)" [ "$(echo "$st" | jget lights)" = null ]
check "abort: no result or temporary directory left" [ "$(ls -A "$T/big/results" | wc -l)" -eq "$nres" ]

# Ctrl-C on a waiting `facet measure` asks the daemon to abort.
nres=$(ls -A "$T/big/results" | wc -l)
"$FACET" measure --sample CC --socket "$BS" >"$T/big/cc.txt" 2>&1 &
cpid=$!
for _ in $(seq 100); do
	grep -qE '"state":"(measuring|fitting)"' <("$FACET" status --json --socket "$BS") && break; sleep 0.01
done
kill -INT $cpid
wait $cpid; rc=$?
check "Ctrl-C on facet measure: exit 5 saying aborted (rc $rc)" rc_and "$rc" 5 grep -q "measurement [0-9]* (sample CC) aborted" "$T/big/cc.txt"
check "  no result left" [ "$(ls -A "$T/big/results" | wc -l)" -eq "$nres" ]

# Reload during a measurement: validated now, applied after it.
id=$("$FACET" measure --no-wait --json --sample RL --socket "$BS" | jget id)
r=$($H req "$BS" '{"cmd":"reload"}')
check "reload while measuring: deferred" [ "$(echo "$r" | jget applied)" = "after the running measurement" ]
for _ in $(seq 200); do
	[ "$("$FACET" status --json --socket "$BS" | jget last.id)" = "$id" ] && break; sleep 0.02
done
check "  the measurement was not disturbed" [ "$("$FACET" status --json --socket "$BS" | jget last.ok)" = true ]
wait_state "$BS" idle
check "  then applied (reload_pending false)" [ "$("$FACET" status --json --socket "$BS" | jget reload_pending)" = false ]
check "  and logged" grep -q "configuration .* reloaded" "$T/big/facetd.log"

"$FACET" measure --sample TERM --socket "$BS" >"$T/big/term_client.txt" 2>&1 &
cpid=$!
for _ in $(seq 100); do
	grep -qE '"state":"(measuring|fitting)"' <("$FACET" status --json --socket "$BS") && break; sleep 0.01
done
# At once: on an idle machine the 400x300 measurement ends within 0.2 s.
t0=$(date +%s%N)
kill -TERM $big_pid
wait $big_pid; rc=$?
ms=$((($(date +%s%N) - t0) / 1000000))
check "SIGTERM during a measurement: exit 0 (rc $rc)" [ $rc -eq 0 ]
check "  within 2 s ($ms ms)" [ $ms -lt 2000 ]
check "  no partial result directory" [ -z "$(ls -A "$T/big/results" | grep -E 'TERM')" ]
check "  LEDs off (sim state at exit)" grep -q "all lights off (sim bench: all off)" "$T/big/facetd.log"
wait $cpid; rc=$?
check "  the waiting client got a clear error (rc $rc)" rc_and "$rc" 1 grep -q "shutting down" "$T/big/term_client.txt"

# SIGINT behaves like SIGTERM.
start big facet.conf || exit 1
big_pid=$dpid
wait_state "$BS" idle
"$FACET" measure --no-wait --sample INT --socket "$BS" >/dev/null
wait_state "$BS" measuring 200
kill -INT $big_pid
wait $big_pid; rc=$?
check "SIGINT during a measurement: exit 0 (rc $rc), no result" rc_and "$rc" 0 [ -z "$(ls -A "$T/big/results" | grep INT)" ]

# --- camera fault: missing frame set, back-off, recovery -------------------
mv "$T/small/frames" "$T/small/frames.away"
FACETD_CLIENT_IDLE_MS=800 start small keep.conf || exit 1
small_pid=$dpid
wait_state "$S" fault
st=$("$FACET" status --json --socket "$S")
check "missing camera: daemon up, state fault" [ "$(echo "$st" | jget state)" = fault ]
check "  status names the fault" [ "$(echo "$st" | jget fault)" != null ]
err=$("$FACET" measure --socket "$S" 2>&1); rc=$?
check "  measure refused with a reason (rc $rc)" rc_and "$rc" 1 grep -q "no camera" <<<"$err"
sleep 3.5   # retries at 1 s, then 2 s after that
n=$(grep -c "camera fault" "$T/small/facetd.log")
check "  fault logged once over several retries ($n)" [ "$n" -eq 1 ]
mv "$T/small/frames.away" "$T/small/frames"
wait_state "$S" idle 120
check "  camera back within the back-off: idle again" [ "$("$FACET" status --json --socket "$S" | jget state)" = idle ]
check "  recovery logged" grep -q "camera back" "$T/small/facetd.log"
stop $small_pid

# --- camera stalls during a measurement (replay stall_after = a GigE cable
# pulled): that measurement fails without a result, the rig is reopened.
gen stall 32 24 6 100 || exit 1
conf stall c.conf '\n'
sed -i 's|^device = frames|device = frames?stall_after=12\ntimeout_ms = 100|; s|^dark_frames = true|dark_frames = true\nmax_retries = 1|' "$T/stall/c.conf"
start stall c.conf || exit 1
spid=$dpid
SS=$T/stall/facetd.sock
wait_state "$SS" idle
check "stall: first measurement fine" "$FACET" measure --sample A --socket "$SS" >/dev/null
err=$("$FACET" measure --sample B --socket "$SS" 2>&1); rc=$?
check "stall: second fails, saying why (rc $rc)" rc_and "$rc" 1 grep -q "measurement 2 (sample B) failed: .*timeout" <<<"$err"
st=$("$FACET" status --json --socket "$SS")
check "  state fault" [ "$(echo "$st" | jget state)" = fault ]
check "  lights off" [ "$(echo "$st" | jget lights)" = null ]
check "  no result for B" [ -z "$(ls "$T/stall/results" | grep -- '-B$')" ]
wait_state "$SS" idle 60
check "  reopened after the back-off: measures again" "$FACET" measure --sample C --socket "$SS" >/dev/null
stop $spid

# --- socket activation: systemd-socket-activate plays facetd.socket ------
if command -v systemd-socket-activate >/dev/null; then
	AS=$T/small/activated.sock
	systemd-socket-activate -l "$AS" "$FACETD" -c "$T/small/keep.conf" 2>>"$T/small/facetd.log" &
	apid=$!
	pids+=("$apid")
	for _ in $(seq 50); do [ -S "$AS" ] && break; sleep 0.05; done
	st=$("$FACET" status --json --socket "$AS" 2>&1)
	check "socket activation: status over the passed socket" [ "$(echo "$st" | jget ok 2>/dev/null)" = true ]
	check "  facetd says it took the passed socket" grep -q "socket passed by systemd" "$T/small/facetd.log"
	check "  and did not create its own" [ ! -e "$S" ]
	kill -TERM $apid; wait $apid; rc=$?
	check "  SIGTERM: exit 0 (rc $rc)" [ $rc -eq 0 ]
else
	echo "SKIP socket activation: systemd-socket-activate not installed"
fi

# --- sd_notify: a test that plays systemd -------------------------------------
N=$T/notify.sock
$H notify-listen "$N" "$T/notify.txt" 20 &
lpid=$!
pids+=("$lpid")
sleep 0.3
NOTIFY_SOCKET=$N WATCHDOG_USEC=400000 sh -c 'WATCHDOG_PID=$$ exec "$0" -c "$1" 2>>"$2"' \
	"$FACETD" "$T/small/keep.conf" "$T/small/facetd.log" &
npid=$!
pids+=("$npid")
sleep 1.5
"$FACET" measure --sample N1 --socket "$S" >/dev/null
sleep 0.5
kill -TERM $npid; wait $npid; rc=$?
sleep 0.2; kill $lpid 2>/dev/null; wait $lpid 2>/dev/null
check "notify: facetd exited 0 under a watchdog" [ $rc -eq 0 ]
check "notify: READY=1" grep -q "READY=1" "$T/notify.txt"
check "notify: STATUS= sent" grep -q "STATUS=" "$T/notify.txt"
check "notify: STATUS= names the idle state" grep -q "STATUS=idle" "$T/notify.txt"
check "notify: STATUS= shows the measurement" grep -qE "STATUS=(measuring|fitting) N1" "$T/notify.txt"
w=$(grep -c "WATCHDOG=1" "$T/notify.txt")
check "notify: WATCHDOG=1 at half of 0.4 s ($w in ~2 s)" [ "$w" -ge 6 ]
check "notify: STOPPING=1" grep -q "STOPPING=1" "$T/notify.txt"
# Without WATCHDOG_PID matching, no keep-alives (sd_watchdog_enabled).
$H notify-listen "$N.2" "$T/notify2.txt" 1.5 &
lpid=$!
sleep 0.3
NOTIFY_SOCKET=$N.2 WATCHDOG_USEC=200000 WATCHDOG_PID=1 "$FACETD" -c "$T/small/keep.conf" 2>>"$T/small/facetd.log" &
npid=$!
pids+=("$npid")
sleep 0.8
kill -TERM $npid; wait $npid
wait $lpid
check "notify: no WATCHDOG=1 for another WATCHDOG_PID" [ "$(grep -c WATCHDOG=1 "$T/notify2.txt")" -eq 0 ]

finish
