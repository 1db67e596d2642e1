#!/bin/bash
# facetd soak: 200 consecutive measurements in replay mode on a
# tiny frame set; the daemon's RSS and open file descriptors must stay flat
# (read from /proc/PID/status and /proc/PID/fd after every measurement).
set -u
. "$(dirname "$0")/daemon_lib.sh"

N=${SOAK_N:-200}
gen tiny 32 24 6 100 || { echo "generator failed"; exit 1; }
conf tiny soak.conf '\n'
sed -i 's/^save_frames = true/save_frames = false\nkeep_last = 5/' "$T/tiny/soak.conf"
sed -i 's/^min_samples = 4/min_samples = 4\nthreads = 1/' "$T/tiny/soak.conf"
# Under ASan freed memory sits in a quarantine (256 MB by default), which
# would read as growth: turn it off so RSS means what it says; LeakSanitizer
# checks for leaks at exit.
asan=0
grep -q __asan_init "$FACETD" && asan=1
[ $asan -eq 1 ] && export ASAN_OPTIONS="${ASAN_OPTIONS:-}:quarantine_size_mb=0:thread_local_quarantine_size_kb=0"
start tiny soak.conf || exit 1
S=$T/tiny/facetd.sock
wait_state "$S" idle
out=$($H soak "$S" "$N" "$dpid")
read -r failed secs rss0 rss1 rssmax fd0 fd1 fdmax < <($PY -c '
import json, sys
d = json.loads(sys.argv[1])
r, f = d["rss_kb"], d["fds"]
w = len(r) // 10          # after a warm-up tenth
h = (len(r) + w) // 2     # RSS dips when malloc hands a block back: compare peaks,
                          # the first half after warm-up against the second
print(d["failed"], "%.1f" % d["seconds"], max(r[w:h]), r[-1], max(r[h:]), f[w], f[-1], max(f[w:]))' "$out")
echo "     $N measurements in $secs s; RSS peak $rss0 kB (first half) -> $rssmax kB (second half), last $rss1; fds $fd0 -> $fd1 (max $fdmax)"
check "soak: $N measurements, none failed ($failed)" [ "$failed" -eq 0 ]
check "soak: RSS peak growth after warm-up $((rssmax - rss0)) kB < 1024 kB" [ $((rssmax - rss0)) -lt 1024 ]
check "soak: fd count flat ($fd0 -> $fd1, max $fdmax)" [ "$fd1" -eq "$fd0" -a "$fdmax" -eq "$fd0" ]
n=$(ls -d "$T"/tiny/results/*Z-soak* | wc -l)
check "soak: retention kept exactly 5 results ($n)" [ "$n" -eq 5 ]
check "soak: no temporaries left" [ -z "$(ls -A "$T/tiny/results" | grep '^\.')" ]
st=$("$FACET" status --json --socket "$S")
check "soak: status counts $N ok" [ "$(echo "$st" | jget counters.measurements_ok)" = "$N" ]
stop "$dpid"
finish
