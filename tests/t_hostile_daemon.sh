#!/bin/bash
# facetd against hostile clients and frame sets: error replies
# that cannot fail (D1), idle timeout on complete requests and eviction of
# the stalest client (D4, 2,000 dribbling connections), a FIFO in the replay
# frame set (D5) with abort and SIGTERM, non-UTF-8 configuration (D2), the
# socket unit's directory mode. Each check asserts the exact outcome.
set -u
. "$(dirname "$0")/daemon_lib.sh"
HH="$PY $top/tests/hostile_helper.py"
ms() { date +%s%3N; }

gen small 32 24 6 || { echo "generator failed"; exit 1; }
S=$T/small/facetd.sock
conf small facet.conf
FACETD_CLIENT_IDLE_MS=1000 start small facet.conf || exit 1
pid=$dpid
wait_state "$S" idle

# --- D1: replies that used to be unbuildable --------------------------------
br=$($HH badreply "$S")
want='bad request: unknown cmd "a'$($PY -c 'print("\u00e9" * 31, end="")')'" (status, measure, abort, lights, reload, history, show)'
check "D1 unknown cmd with a cut UTF-8 character: the exact error, cut on a character boundary" \
	[ "$(echo "$br" | jget unknown_cmd.0.error)" = "$want" ]
for k in unknown_cmd light_name light_name_odd measure_sample; do
	check "D1 $k: an error reply, then the pipelined status is answered" \
		[ "$(echo "$br" | jget $k.0.ok)" = false -a "$(echo "$br" | jget $k.1.ok)" = true ]
done
e=$(echo "$br" | jget light_name.0.error)
check "D1 lights: message starts 'no light named' (${#e} characters)" re "$e" '^no light named "'

# --- D4: idle timeout counts complete requests only --------------------------
dr=$($HH dribble "$S" 3)
sc=$(echo "$dr" | jget slow_closed_s)
check "D4 a client dribbling spaces is closed after the 1 s idle timeout ($sc s)" \
	$PY -c "import sys; v=$sc; sys.exit(not (v is not None and 0.9 <= v <= 1.8))" 2>/dev/null
check "D4 a client sending a request every 0.3 s stays ($(echo "$dr" | jget chatty_replies) replies)" \
	[ "$(echo "$dr" | jget chatty_closed_s)" = null -a "$(echo "$dr" | jget chatty_replies)" -ge 8 ]
stop $pid

# 2,000 connections dribbling a byte every 0.5 s for 3 s (the default 30 s
# idle timeout never fires): new clients' status within 1 s.
start small facet.conf || exit 1
pid=$dpid
fl=$($HH flood "$S" 2000 3)
echo "flood: $fl"
check "D4 2000 dribbling connections: 5 new clients answered (worst $(echo "$fl" | jget worst_ms) ms)" \
	$PY -c "import sys,json; d=json.loads(sys.argv[1]); sys.exit(not (d['status_ok'] == 5 and d['worst_ms'] < 1000))" "$fl"
check "D4   the daemon closed the stalest of them ($(echo "$fl" | jget closed_by_daemon))" \
	[ "$(echo "$fl" | jget closed_by_daemon)" -ge 900 ]
check "D4   still alive and measuring" "$FACET" measure --sample after-flood --socket "$S" >/dev/null
stop $pid

# --- D5: a FIFO in the replay frame set ---------------------------------------
cp -r "$T/small" "$T/fifo"
rm -rf "$T/fifo/results"
sed -i "s#$T/small#$T/fifo#g" "$T/fifo/facet.conf"
S=$T/fifo/facetd.sock
victim=$(ls "$T/fifo/frames" | grep -m1 '^L1-')
# (a) swapped in after the rig opened: the measurement fails naming it
start fifo facet.conf || exit 1
pid=$dpid
wait_state "$S" idle
rm "$T/fifo/frames/$victim"; mkfifo "$T/fifo/frames/$victim"
t0=$(ms)
out=$(timeout 10 "$FACET" measure --sample F1 --json --socket "$S" 2>&1); rc=$?
dt=$(( $(ms) - t0 ))
fifo_failed() { [ "$dt" -lt 5000 ] && [ "$rc" -eq 1 ] && grep -q "$victim: a FIFO, not a regular file" <<<"$out"; }
check "D5 FIFO frame: measurement fails within 5 s naming the file ($dt ms, rc $rc)" fifo_failed
# The replay "camera" failed while recording: facetd drops it and reopens
# it, which fails naming the file until the set is repaired (a fault, as
# for any camera that stops working); either way it keeps answering.
idle_or_fault_naming() {
	local st
	for _ in $(seq 40); do
		st=$("$FACET" status --json --socket "$S" 2>/dev/null) || return 1
		case "$(jget state <<<"$st")" in
		idle) return 0 ;;
		fault) jget fault <<<"$st" | grep -q "$victim" && return 0 ;;
		esac
		sleep 0.1
	done
	return 1
}
check "D5   daemon answering after it: idle, or a fault naming the file" idle_or_fault_naming
t0=$(ms); stop $pid; dt=$(( $(ms) - t0 ))
check "D5   SIGTERM: exit within 2 s ($dt ms)" [ $dt -lt 2000 ]
# (b) there at start: the rig does not open; status says why, naming it
start fifo facet.conf || exit 1
pid=$dpid
wait_state "$S" fault 100
f=$("$FACET" status --json --socket "$S" | jget fault)
check "D5 FIFO at startup: state fault naming the file" grep -q "$victim: a FIFO, not an image file" <<<"$f"
t0=$(ms); stop $pid; dt=$(( $(ms) - t0 ))
check "D5   SIGTERM: exit within 2 s ($dt ms)" [ $dt -lt 2000 ]
# (c) abort and SIGTERM during a measurement of a good set
rm "$T/fifo/frames/$victim"; cp "$T/small/frames/$victim" "$T/fifo/frames/$victim"
start fifo facet.conf || exit 1
pid=$dpid
wait_state "$S" idle
ab=$($HH abort "$S")
echo "abort: $ab"
aborted() { $PY -c "import sys,json; d=json.loads(sys.argv[1]); sys.exit(not (d['aborted'] is True and
	d['state'] == 'idle' and d['idle_ms'] < 2000 and d['last_id'] == d['measure_id'] and d['last_aborted'] is True))" "$ab"; }
check "D5 abort during a measurement: aborted, idle again within 2 s ($(echo "$ab" | jget idle_ms) ms)" aborted
"$FACET" measure --no-wait --sample T1 --socket "$S" >/dev/null
t0=$(ms); stop $pid; rc=$?; dt=$(( $(ms) - t0 ))
check "D5 SIGTERM during a measurement: exit within 2 s ($dt ms)" [ $dt -lt 2000 ]

# --- D2: non-UTF-8 in the configuration ---------------------------------------
conf small latin1.conf
printf '[sample]\nid = caf\xe9\n' >>"$T/small/latin1.conf"
n=$(grep -c '' "$T/small/latin1.conf")
out=$("$FACETD" --check-config -c "$T/small/latin1.conf" 2>&1); rc=$?
check "D2 non-UTF-8 [sample] id: --check-config fails with FILE:LINE (rc $rc)" \
	rc_and $rc 1 grep -qF "$T/small/latin1.conf:$n: line: not valid UTF-8 (byte 0xe9 at column 9)" <<<"$out"

# --- the socket unit's directory ----------------------------------------------
dir_modes() {
	[ "$(grep -E '^DirectoryMode=' "$top/systemd/facetd.socket")" = DirectoryMode=0750 ] &&
		grep -qx 'RuntimeDirectoryMode=0750' "$top/systemd/facetd.service"
}
check "facetd.socket DirectoryMode=0750, as the service's RuntimeDirectoryMode" dir_modes
finish
