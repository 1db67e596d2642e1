#!/bin/sh
# make bench: fit throughput and peak memory on a 640x480 frame set with
# 40 LEDs x 2 exposures (tests/data/bench.conf), planar and fit_normals,
# then the numpy reference on the same data and the fit_normals / planar
# CPU ratio on a 96-light sphere (scripts/bench-normals.sh).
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
