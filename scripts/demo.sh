#!/bin/sh
# make demo: renders a 320x240 frame set of a sample with four roughness
# regions (sigma_alpha = 3, 6, 10, 16 deg; 40 LEDs, 12-bit, 2-exposure HDR,
# dark frames, shot + read noise), fits it and prints recovered against true.
set -eu
BUILD=${1:-build}
out=${DEMO_DIR:-$BUILD/demo}
rm -rf "$out"
mkdir -p "$out"
echo "demo: rendering $out/frames (tests/data/demo.conf: 40 LEDs, exposures 1000 and 8000 us)"
"$BUILD/facet" render -c tests/data/demo.conf -o "$out/frames" \
	--sigma-regions 3,6,10,16 --kd 400000 --ks 8000000 --noise --ambient 40 --seed 1 --truth
echo "demo: fitting"
"$BUILD/facet" fit -i "$out/frames" -o "$out/result" --quiet
"$BUILD/tests/tool_compare" "$out/result" "$out/frames" 4
echo "demo: maps, report.json and preview.png in $out/result"
