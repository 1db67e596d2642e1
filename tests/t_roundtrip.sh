#!/bin/bash
# render -> fit round trips against ground truth (acceptance):
#  1. 12-bit, shot + read noise, 2-exposure HDR (long exposure saturates on
#     the narrow lobes), dark frames with an ambient offset, 4 frames per
#     exposure, regions sigma = 3/6/10/16 deg: median |rel err| <= 0.5%
#     per region, p90 <= 5%, median k_d and k_s error <= 1%;
#  2. the same noise-free: every region median and p90 <= 0.05%;
#  3. a glossy sphere with fit_normals (orthographic camera, distant LEDs):
#     mean normal error <= 0.5 deg noise-free and <= 1.5 deg with noise,
#     roughness as above, over the cap where the LED dome samples the lobe.
# Prints "N passed, N failed" last.
set -u
B=${FACET_BUILD:-build}
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
pass=0 fail=0
check() { # name command...
	local name=$1
	shift
	if "$@" >"$T/out" 2>&1; then
		pass=$((pass + 1))
		echo "ok   $name"
	else
		fail=$((fail + 1))
		echo "FAIL $name"
	fi
	sed 's/^/     /' "$T/out"
}
roundtrip() { # tag conf render-args... -- compare-args...
	local tag=$1 conf=$2
	shift 2
	local rargs=() cargs=()
	while [ $# -gt 0 ] && [ "$1" != -- ]; do rargs+=("$1"); shift; done
	shift
	cargs=("$@")
	"$B/facet" render -c "$conf" -o "$T/$tag-frames" "${rargs[@]}" --truth >/dev/null &&
		"$B/facet" fit -i "$T/$tag-frames" -o "$T/$tag-result" --quiet &&
		"$B/tests/tool_compare" "$T/$tag-result" "$T/$tag-frames" "${cargs[@]}"
}
K="--kd 400000 --ks 8000000"
check "noisy 4-region round trip" roundtrip noisy tests/data/roundtrip.conf \
	--sigma-regions 3,6,10,16 $K --noise --ambient 40 --seed 11 -- \
	4 --max-median 0.005 --max-p90 0.05 --max-kd 0.01 --max-ks 0.01
check "noise-free 4-region round trip" roundtrip clean tests/data/roundtrip.conf \
	--sigma-regions 3,6,10,16 $K --ambient 40 -- \
	4 --max-median 0.0005 --max-p90 0.0005 --max-kd 0.0005 --max-ks 0.0005
check "sphere, fit_normals, noise-free" roundtrip sphere0 tests/data/sphere.conf \
	--sigma-deg 6 $K --sphere 4 -- \
	1 --max-median 0.0005 --max-p90 0.005 --max-normal-deg 0.5 --cap-deg 20
check "sphere, fit_normals, noisy" roundtrip sphere1 tests/data/sphere.conf \
	--sigma-deg 6 $K --sphere 4 --noise --ambient 40 --seed 5 -- \
	1 --max-median 0.005 --max-p90 0.05 --max-normal-deg 1.5 --cap-deg 20
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
