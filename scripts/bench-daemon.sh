#!/bin/bash
# make bench: a daemon measurement (replay camera at full speed, no frame
# period, save_frames = false) against the offline `facet fit` of the same
# 640x480, 40 LEDs x 2 exposures set (tests/data/bench.conf), run
# interleaved, RUNS times each (default 3); prints the medians and their
# ratio. facetd is started on a socket in a temporary directory, as
# tests/daemon_lib.sh does. facetd's worker runs at nice 10 (daemon/worker.c),
# so the offline fit runs at the same niceness (NICE=0 to change): on a
# loaded machine both then compete alike for the CPUs.
#   scripts/bench-daemon.sh [BUILD]        (RUNS=5 for more runs; SAVE_FRAMES=true
#                                          to keep the frames, PNG-encoded)
set -eu
BUILD=${1:-build}
RUNS=${RUNS:-3}
NICE=${NICE:-10}
SAVE_FRAMES=${SAVE_FRAMES:-false}
top=$(cd "$(dirname "$0")/.." && pwd)
FACET=$BUILD/facet
FACETD=$BUILD/facetd
work=$(mktemp -d)
dpid=
cleanup() {
	[ -n "$dpid" ] && kill -TERM "$dpid" 2>/dev/null && wait "$dpid" 2>/dev/null
	rm -rf "$work"
}
trap cleanup EXIT

"$FACET" render -c "$top/tests/data/bench.conf" -o "$work/set" --noise >/dev/null 2>"$work/render.log" || { cat "$work/render.log"; exit 1; }
sed -e "s|^device = .*|device = $work/set|" -e "s|^directory = .*|directory = $work/results|" \
    -e "s|^save_frames = .*|save_frames = $SAVE_FRAMES|" -e "s|^socket = .*|socket = $work/facetd.sock|" \
    "$work/set/facet.conf" >"$work/facetd.conf"
grep -q "^device = $work/set\$" "$work/facetd.conf" && grep -q "^save_frames = $SAVE_FRAMES\$" "$work/facetd.conf"

"$FACETD" -c "$work/facetd.conf" 2>>"$work/facetd.log" &
dpid=$!
for _ in $(seq 200); do
	"$FACET" status --socket "$work/facetd.sock" >/dev/null 2>&1 && break
	sleep 0.05
done
"$FACET" status --socket "$work/facetd.sock" >/dev/null

TIMEFORMAT='%U %S'
now() { date +%s.%N; }
cpu_of() { awk '{print ($14 + $15) / '"$(getconf CLK_TCK)"'}' "/proc/$1/stat"; }
median() { sort -g | awk '{v[NR] = $1} END {print v[int((NR + 1) / 2)]}'; }

# Not counted: the replay camera decodes its frame set once, on first use
# (a real camera has nothing to decode).
"$FACET" measure -q --sample warm-up --socket "$work/facetd.sock" >/dev/null 2>&1
: >"$work/fit.txt"
: >"$work/measure.txt"
for i in $(seq "$RUNS"); do
	t0=$(now)
	{ time nice -n "$NICE" "$FACET" fit -q -i "$work/set" -o "$work/fit$i" >/dev/null 2>&1; } \
		2>"$work/time.txt"    # bash's time, TIMEFORMAT: user and system seconds
	t1=$(now)
	echo "$t0 $t1 $(cat "$work/time.txt")" | awk '{print $2 - $1, $3 + $4}' >>"$work/fit.txt"

	c0=$(cpu_of "$dpid")
	t0=$(now)
	"$FACET" measure -q --sample B$i --socket "$work/facetd.sock" >/dev/null 2>&1
	t1=$(now)
	c1=$(cpu_of "$dpid")
	echo "$t0 $t1 $c0 $c1" | awk '{print $2 - $1, $4 - $3}' >>"$work/measure.txt"
done

fw=$(cut -d' ' -f1 "$work/fit.txt" | median)
fc=$(cut -d' ' -f2 "$work/fit.txt" | median)
mw=$(cut -d' ' -f1 "$work/measure.txt" | median)
mc=$(cut -d' ' -f2 "$work/measure.txt" | median)
printf 'bench: daemon   measurement (replay, no frame period, save_frames = %s) %.3f s wall, %.2f s CPU (median of %d)\n' "$SAVE_FRAMES" "$mw" "$mc" "$RUNS"
printf 'bench: daemon   offline facet fit of the same set (nice %d) %.3f s wall, %.2f s CPU (median of %d, interleaved)\n' "$NICE" "$fw" "$fc" "$RUNS"
printf 'bench: daemon   measurement / offline fit = %.2f x wall, %.2f x CPU (load average %s)\n' \
	"$(awk "BEGIN {print $mw / $fw}")" "$(awk "BEGIN {print $mc / $fc}")" "$(cut -d' ' -f1-3 /proc/loadavg)"
