#!/bin/bash
# make check-arm64: cross-builds facet for 64-bit ARM (aarch64-linux-gnu-gcc
# against Debian's arm64 multiarch -dev packages), runs every unit test
# program under qemu-aarch64, then fits the round-trip frame sets on both
# architectures and requires every map to agree to MAX_REL (default 1e-9)
# relative, with NaN at the same pixels. The x86-64 side runs the fit's
# 4-lane build (FACET_FIT_ISA=v3, model/fit_internal.h), whose operations
# are those of arm64's; an AVX-512 CPU's 8-lane build adds its sums in
# another order. Prints "N passed, N failed" last.
# The arm64 build has libgpiod; Aravis, libcamera and OpenCV are left out.
set -u
top=$(cd "$(dirname "$0")/.." && pwd)
cd "$top" || exit 1
A=build-arm64
MAX_REL=${MAX_REL:-1e-9}
# The programs run on Debian's arm64 multiarch runtime (libc6:arm64 and the
# libraries beside it in /usr/lib/aarch64-linux-gnu), found from "/". Not on
# the cross toolchain's own sysroot (-L /usr/aarch64-linux-gnu): its glibc
# (libc6-arm64-cross 2.36-8cross1) never returns from the first
# pthread_create() under qemu-aarch64 7.2 (the guest spins before clone; a
# five-line program that starts one thread shows it), which made every
# threaded test (fit, render, sequencer) and fork() in a threaded test look
# like a time-out. libc6:arm64 2.36-9+deb12u* runs them.
QEMU="qemu-aarch64 -L /"
JOBS=${JOBS:-2}

scripts/install-deps-arm64.sh || { echo "check-arm64: cannot install the arm64 toolchain"; exit 1; }
echo "== cross-build in $A"
PKG_CONFIG_LIBDIR=/usr/lib/aarch64-linux-gnu/pkgconfig:/usr/share/pkgconfig \
	make -j"$JOBS" BUILD=$A CC=aarch64-linux-gnu-gcc CXX=aarch64-linux-gnu-gcc \
	OPENCV_INC=/nonexistent tests || { echo "check-arm64: cross-build failed"; exit 1; }
file -b "$A/facet" | grep -q 'ARM aarch64' || { echo "check-arm64: $A/facet is not aarch64"; exit 1; }
make -j"$JOBS" build/facet build/tests/tool_mapdiff >/dev/null || exit 1

# Tests run build/ programs through $FACET_BUILD: give them wrappers that
# start the arm64 binaries under qemu (no binfmt_misc needed).
R=$A/qemu
mkdir -p "$R"
ln -sfn ../tests "$R/tests"
for b in facet facetd; do
	printf '#!/bin/sh\nexec %s "%s" "$@"\n' "$QEMU" "$top/$A/$b" >"$R/$b"
	chmod +x "$R/$b"
done

log=$(mktemp)
T=$(mktemp -d)
trap 'rm -rf "$log" "$T"' EXIT
# Each unit program runs through a wrapper that notes its exit status and
# wall time under qemu, listed after the run.
printf '%s\n' '#!/bin/sh' 's=$(date +%s.%N)' "$QEMU \"\$@\"" 'rc=$?' \
	"echo \"\$(basename \"\$1\") \$rc \$s \$(date +%s.%N)\" >>\"$T/times\"" \
	'exit $rc' >"$R/qemu-timed"
chmod +x "$R/qemu-timed"
# FACET_TEST_EMULATED: tests leave out CPU-time targets of the real target
# machine (the emulator's time says nothing of it); every result is judged.
# The fit under qemu runs ~20x slower than native (test_fit_render: ~10 s
# of CPU natively): a 30-minute guard against a hang, not a time target.
FACET_TEST_EMULATED=1 FACET_TEST_TIMEOUT=${FACET_TEST_TIMEOUT:-1800} \
	FACET_TEST_WRAPPER=$R/qemu-timed TESTS="test_" \
	scripts/run-tests.sh "$R" | tee "$log"
echo "== wall time of each unit program under qemu-aarch64"
awk '{printf "  %-24s exit %-3d %7.1f s\n", $1, $2, $4 - $3}' "$T/times" 2>/dev/null
line=$(tail -n 1 "$log")
pass=$(echo "$line" | awk '{print $1}')
fail=$(echo "$line" | awk '{print $3}')
skip=$(echo "$line" | awk '{print $5}')

echo "== fit on x86-64 and on arm64: maps agree to $MAX_REL relative"
agree() { # tag conf render-args...
	local tag=$1 conf=$2
	shift 2
	if build/facet render -c "$conf" -o "$T/$tag-frames" "$@" >/dev/null &&
		FACET_FIT_ISA=v3 build/facet fit -i "$T/$tag-frames" -o "$T/$tag-x86" --quiet &&
		/usr/bin/time -f "     arm64 fit under qemu: %e s wall, %U s user" \
			$QEMU "$A/facet" fit -i "$T/$tag-frames" -o "$T/$tag-arm64" --quiet &&
		build/tests/tool_mapdiff "$T/$tag-x86" "$T/$tag-arm64" "$MAX_REL" >"$T/out" 2>&1; then
		pass=$((pass + 1)); echo "ok   $tag"
	else
		fail=$((fail + 1)); echo "FAIL $tag"
	fi
	sed 's/^/     /' "$T/out" 2>/dev/null
	rm -f "$T/out"
}
K="--kd 400000 --ks 8000000"
agree noisy tests/data/roundtrip.conf --sigma-regions 3,6,10,16 $K --noise --ambient 40 --seed 11
agree clean tests/data/roundtrip.conf --sigma-regions 3,6,10,16 $K --ambient 40
agree sphere0 tests/data/sphere.conf --sigma-deg 6 $K --sphere 4
agree sphere1 tests/data/sphere.conf --sigma-deg 6 $K --sphere 4 --noise --ambient 40 --seed 5
echo "$pass passed, $fail failed, ${skip:-0} skipped"
[ "$fail" -eq 0 ]
