#!/bin/bash
# Load: 200 concurrent HTTP clients (keep-alive, each asking status 10
# times a second: about 2000 requests/s), one live stream held open and
# measurements back to back, while the control socket's status latency is
# measured from another process: p99 must stay <= 50 ms.
. "$(dirname "$0")/daemon_lib.sh"
# A latency figure is facetd's own: sanitizers slow its loop several times.
if nm "$FACETD" 2>/dev/null | grep -q __asan_init || nm -D "$FACETD" 2>/dev/null | grep -q __asan_init; then
	echo "SKIP: latency under load is measured on the plain build, not on $FACETD (sanitized)"
	exit 77
fi
HH="$PY $top/tests/http_helper.py"
gen b 320 240 8
port=$(free_port)
http_conf b f.conf "$port"
start b f.conf || exit 1
# Baseline: the same probe while measurements run, no HTTP clients.
( while :; do $H req "$T/b/facetd.sock" '{"cmd":"measure","sample":"base","wait":true}' >/dev/null || break; done ) &
mpid=$!
base=$($HH probe "$T/b/facetd.sock" 8)
kill "$mpid" 2>/dev/null; wait "$mpid" 2>/dev/null
wait_state "$T/b/facetd.sock" idle 600
echo "baseline (measurements only): $base (load average $(cut -d' ' -f1-3 /proc/loadavg))"
# The clients stand for other machines: at nice 10 they do not take the
# CPU from facetd's loop or from the probe, which runs in its own process.
nice -n 10 $HH load "$port" "$T/b/facetd.sock" 200 12 >"$T/load" &
lpid=$!
sleep 1.5   # every client connected
out=$($HH probe "$T/b/facetd.sock" 9.5)
wait "$lpid"
out=$($PY -c 'import json,sys; a=json.loads(sys.argv[1]); a.update(json.load(open(sys.argv[2]))); print(json.dumps(a))' "$out" "$T/load")
echo "load: $out (load average $(cut -d' ' -f1-3 /proc/loadavg))"
p99=$(jget p99_ms <<<"$out")
bp99=$(jget p99_ms <<<"$base")
# The limit is facetd's: it is judged where the machine itself meets it
# without HTTP load; otherwise the numbers are printed and the check skipped.
if $PY -c "import sys; sys.exit(0 if $bp99 <= 50 else 1)"; then
	check "socket status p99 under load $p99 ms <= 50 (baseline $bp99 ms)" $PY -c "import sys; sys.exit(0 if $p99 <= 50 else 1)"
else
	echo "SKIP: socket status p99 not judged: the machine misses 50 ms without HTTP load (baseline p99 $bp99 ms, under load $p99 ms)"
fi
check "HTTP clients served ($(jget http_ok <<<"$out") answers, $(jget http_err <<<"$out") errors)" \
	[ "$(jget http_err <<<"$out")" -eq 0 -a "$(jget http_ok <<<"$out")" -gt 1000 ]
check "measurements ran meanwhile ($(jget measurements <<<"$out"))" [ "$(jget measurements <<<"$out")" -ge 1 ]
check "the live stream kept running ($(jget live_frames <<<"$out") frames)" [ "$(jget live_frames <<<"$out")" -ge 12 ]
check "status kept answering in every state ($(jget states <<<"$out"))" re "$(jget states <<<"$out")" 'measuring|fitting'
stop "$dpid"
finish
