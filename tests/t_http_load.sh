#!/bin/bash
# Load: 200 concurrent HTTP clients (keep-alive, each asking status 10
# times a second: about 2000 requests/s), one live stream held open and
# measurements back to back, while the control socket's status latency is
# measured from another process: p99 must stay <= 50 ms.
. "$(dirname "$0")/daemon_lib.sh"
HH="$PY $top/tests/http_helper.py"
gen b 320 240 8
port=$(free_port)
http_conf b f.conf "$port"
start b f.conf || exit 1
out=$($HH load "$port" "$T/b/facetd.sock" 200 12)
echo "load: $out (load average $(cut -d' ' -f1-3 /proc/loadavg))"
p99=$(jget p99_ms <<<"$out")
check "socket status p99 under load $p99 ms <= 50" $PY -c "import sys; sys.exit(0 if $p99 <= 50 else 1)"
check "HTTP clients served ($(jget http_ok <<<"$out") answers, $(jget http_err <<<"$out") errors)" \
	[ "$(jget http_err <<<"$out")" -eq 0 -a "$(jget http_ok <<<"$out")" -gt 1000 ]
check "measurements ran meanwhile ($(jget measurements <<<"$out"))" [ "$(jget measurements <<<"$out")" -ge 1 ]
check "the live stream kept running ($(jget live_frames <<<"$out") frames)" [ "$(jget live_frames <<<"$out")" -ge 12 ]
check "status kept answering in every state ($(jget states <<<"$out"))" re "$(jget states <<<"$out")" 'measuring|fitting'
stop "$dpid"
finish
