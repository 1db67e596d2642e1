#!/bin/sh
# make bench: fit throughput and peak memory on a 640x480 frame set with
# 40 LEDs x 2 exposures (tests/data/bench.conf), planar and fit_normals,
# then the numpy reference on the same data; the fit_normals / planar CPU
# ratio on a 96-light sphere (scripts/bench-normals.sh); then the whole
# `facet fit` process on a 320x240 set against numpy fitting all of its
# pixels; then a daemon measurement against the offline fit
# (scripts/bench-daemon.sh).
set -eu
BUILD=${1:-build}
work=${BENCH_DIR:-$BUILD/bench}
mkdir -p "$work"
echo "bench: $(nproc) CPUs: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //')"
"$BUILD/tests/bench_fit" tests/data/bench.conf "$work" | tee "$work/bench.txt"
rate=$(grep 'planar ' "$work/bench.txt" | grep -o '[0-9]* pixel fits/s' | head -1 | cut -d' ' -f1)
/usr/bin/python3 tests/ref/fit_numpy.py "$work/numpy.bin" "$rate"
# fit_normals against the planar fit of one 96-light frame set, whole process.
scripts/bench-normals.sh "$BUILD" | tee "$work/bench-normals.txt"

# The whole `facet fit` process (start-up, decode and merge, fit, writing
# the durable result) on a 320x240 set with 40 LEDs x 2 exposures, median
# wall time of 7 runs after one not counted, against the numpy reference
# fitting all its pixels.
small=$work/small
mkdir -p "$small"
/usr/bin/python3 scripts/gen-dome-conf.py 40 320 240 1200 >"$small/b.conf"
rm -rf "$small/set"
"$BUILD/facet" render -c "$small/b.conf" -o "$small/set" --sigma-deg 5 --noise >/dev/null 2>&1 ||
	{ echo "bench: rendering the 320x240 set failed"; exit 1; }
# On disk before the timing, as a recorded set is: else each run's fsyncs
# of its results also wait for the write-back of the set just rendered.
sync
# Timed by the parent from the spawn of facet to its exit (as in
# bench-normals.sh), not between two `date` processes: on this project's VM
# their start-up alone put 8-9 ms into every run (11-13 ms around /bin/true).
walls=$(/usr/bin/python3 - "$BUILD/facet" "$small" <<'EOF'
import shutil, subprocess, sys, time
facet, small = sys.argv[1], sys.argv[2]
runs = []
for i in range(8):
    shutil.rmtree(small + "/out", ignore_errors=True)
    t0 = time.monotonic()
    p = subprocess.run([facet, "fit", "-c", small + "/b.conf", "-i", small + "/set",
                        "-o", small + "/out", "--quiet"], stderr=subprocess.DEVNULL)
    t1 = time.monotonic()
    if p.returncode != 0:
        sys.exit("bench: facet fit of the 320x240 set failed")
    runs.append(round((t1 - t0) * 1e6))
# The first run, not counted, warms the caches. Reported besides: it, and
# the median of the first three runs (the figure of this bench before it
# took seven).
print(" ".join(str(r) for r in runs[1:]))
print("%d %d" % (runs[0], sorted(runs[:3])[1]))
EOF
)
warmup=$(echo "$walls" | sed -n 2p | cut -d' ' -f1)
first3=$(echo "$walls" | sed -n 2p | cut -d' ' -f2)
walls=$(echo "$walls" | sed -n 1p)
facet_s=$(printf '%s\n' $walls | sort -n | sed -n 4p | awk '{printf "%.4f", $1 / 1e6}')
echo "bench: facet fit whole process, 7 runs (us): $walls (warm-up $warmup us; median of the first three $first3 us)"
first3_s=$(awk -v a="$first3" 'BEGIN { printf "%.4f", a / 1e6 }')
"$BUILD/tests/bench_fit" --dump-all "$small/b.conf" "$small/set" "$small/out" "$small/numpy.bin"
/usr/bin/python3 tests/ref/fit_numpy.py "$small/numpy.bin" "$rate" | tee "$small/numpy.txt"
numpy_s=$(grep -o 'pixels in [0-9.]* s' "$small/numpy.txt" | awk '{print $3}')
echo "facet fit whole process $facet_s s vs numpy $numpy_s s: $(awk -v a="$facet_s" -v b="$numpy_s" 'BEGIN { printf "%.0f", b / a }')× (the first three runs' median: $(awk -v a="$first3_s" -v b="$numpy_s" 'BEGIN { printf "%.0f", b / a }')×)"
# A daemon measurement against the offline fit of the same set (interleaved).
"$(dirname "$0")/bench-daemon.sh" "$BUILD" | tee -a "$work/bench.txt"
