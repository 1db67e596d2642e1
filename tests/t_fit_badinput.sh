#!/bin/bash
# `facet fit` on bad input: one line on stderr naming the file (and field or
# line), a non-zero exit, no result directory and no temporary left behind.
# Runs under the sanitizer build too, so a crash or a sanitizer
# report fails it. Prints "N passed, N failed" last.
set -u
B=${FACET_BUILD:-build}
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
pass=0 fail=0

python3 scripts/gen-dome-conf.py 8 32 24 300 fit.min_samples=4 > "$T/small.conf"
"$B/facet" render -c "$T/small.conf" -o "$T/good" --sigma-deg 6 --kd 400000 --ks 8000000 >/dev/null || exit 1
python3 scripts/gen-dome-conf.py 8 16 12 150 fit.min_samples=4 > "$T/other.conf"
"$B/facet" render -c "$T/other.conf" -o "$T/other" --sigma-deg 6 >/dev/null || exit 1

# expect NAME SET PATTERN: the fit must fail with one stderr line matching PATTERN.
expect() {
	local name=$1 set=$2 pattern=$3 out="$T/out-$1" rc lines
	"$B/facet" fit -i "$set" -o "$out" --quiet >"$T/stdout" 2>"$T/stderr"
	rc=$?
	lines=$(wc -l <"$T/stderr")
	leftovers=$(find "$T" -maxdepth 1 -name ".out-$name*" -o -maxdepth 1 -name "out-$name" | wc -l)
	if [ "$rc" -ne 0 ] && [ "$rc" -lt 128 ] && [ "$lines" -eq 1 ] && grep -qE "$pattern" "$T/stderr" &&
		[ "$leftovers" -eq 0 ]; then
		pass=$((pass + 1))
		echo "ok   $name: $(cat "$T/stderr")"
	else
		fail=$((fail + 1))
		echo "FAIL $name: exit $rc, $lines stderr lines, $leftovers left over, expected /$pattern/:"
		sed 's/^/     /' "$T/stderr" | head -20
	fi
}
variant() { rm -rf "$T/$1"; cp -r "$T/good" "$T/$1"; }

variant garbage; echo '{ "format": "facet-frameset/1", "width": 32,, }' >"$T/garbage/frameset.json"
expect malformed-manifest "$T/garbage" 'garbage/frameset.json:[0-9]+'

variant trunc; head -c 300 "$T/good/frameset.json" >"$T/trunc/frameset.json"
expect truncated-manifest "$T/trunc" 'trunc/frameset.json'

variant badfield; sed -i '0,/"exposure_us": 1000/s//"exposure_us": -5/' "$T/badfield/frameset.json"
expect bad-field "$T/badfield" 'badfield/frameset.json.*exposure_us'

variant missing; rm "$T/missing/L3-e8000-0.png"
expect missing-frame "$T/missing" 'L3-e8000-0.png'

variant size; cp "$T/other/L2-e1000-0.png" "$T/size/L2-e1000-0.png"
expect wrong-size "$T/size" 'L2-e1000-0.png.*16x12'

variant truncpng; head -c 200 "$T/good/L5-e1000-0.png" >"$T/truncpng/L5-e1000-0.png"
expect truncated-png "$T/truncpng" 'L5-e1000-0.png.*(truncated|corrupt)'

# A float TIFF frame with NaN: a fit result map has NaN outside the ROI.
sed 's/^id = demo$/id = demo\nroi = 0, 0, 8, 8/' "$T/small.conf" >"$T/roi.conf"
"$B/facet" fit -i "$T/good" -o "$T/roi-result" -c "$T/roi.conf" --quiet
variant nan; cp "$T/roi-result/sigma_alpha.tiff" "$T/nan/L4.tiff"
sed -i 's/"L4-e1000-0.png"/"L4.tiff"/' "$T/nan/frameset.json"
expect nan-in-tiff "$T/nan" 'L4.tiff.*NaN'

variant nolight; printf '\n[light L99]\nposition = 0, 100, 300\nintensity = 1\n' >>"$T/nolight/facet.conf"
expect light-without-frames "$T/nolight" 'L99'

variant unknown; sed -i 's/^\[fit\]$/[fit]\nsigma_guess = 3/' "$T/unknown/facet.conf"
expect unknown-key "$T/unknown" 'facet.conf:[0-9]+: .*sigma_guess'

variant nodir; rm -rf "$T/nodir"
expect no-frameset "$T/nodir" 'nodir'

# The result directory is never overwritten.
mkdir "$T/exists"
"$B/facet" fit -i "$T/good" -o "$T/exists" --quiet 2>"$T/stderr"
if [ $? -ne 0 ] && grep -q 'exists' "$T/stderr" && [ -z "$(ls -A "$T/exists")" ]; then
	pass=$((pass + 1)); echo "ok   existing-output: $(cat "$T/stderr")"
else
	fail=$((fail + 1)); echo "FAIL existing-output"
fi
# Usage errors exit 2.
"$B/facet" fit -i "$T/good" 2>/dev/null
if [ $? -eq 2 ]; then pass=$((pass + 1)); echo "ok   usage"; else fail=$((fail + 1)); echo "FAIL usage"; fi
# An empty -o is refused before any work (it used to fail after the fit),
# leaving nothing in the working directory.
(cd "$T" && "$B/facet" fit -i "$T/good" -o "" --quiet >"$T/stdout" 2>"$T/stderr"); rc=$?
if [ $rc -eq 2 ] && grep -q '^facet fit: -o: empty path' "$T/stderr" && ! grep -q . "$T/stdout" &&
	[ -z "$(find "$T" -maxdepth 1 -name '..tmp-*')" ]; then
	pass=$((pass + 1)); echo "ok   empty -o: $(head -1 "$T/stderr")"
else
	fail=$((fail + 1)); echo "FAIL empty -o: exit $rc: $(head -1 "$T/stderr")"
fi

# A sample id that is not UTF-8 would end in report.json: refused up front.
"$B/facet" fit -i "$T/good" -o "$T/latin1" --sample "$(printf 'caf\xe9')" >/dev/null 2>"$T/stderr"; rc=$?
if [ $rc -eq 2 ] && grep -q -- '--sample: not valid UTF-8 (byte 0xe9 at offset 3)' "$T/stderr" && [ ! -e "$T/latin1" ]; then
	pass=$((pass + 1)); echo "ok   non-UTF-8 --sample: $(head -1 "$T/stderr")"
else
	fail=$((fail + 1)); echo "FAIL non-UTF-8 --sample: exit $rc: $(head -1 "$T/stderr")"
fi
# A killed facet fit leaves its temporary; the next fit into the same
# name removes it (its lock is free), a live one's is never touched.
mkdir -p "$T/.again.tmp-fit-AbCdEf/maps"
"$B/facet" fit -i "$T/good" -o "$T/again" --quiet >/dev/null 2>"$T/stderr"; rc=$?
if [ $rc -eq 0 ] && [ -f "$T/again/report.json" ] && [ ! -e "$T/.again.tmp-fit-AbCdEf" ]; then
	pass=$((pass + 1)); echo "ok   a killed fit's temporary is removed by the next fit of that name"
else
	fail=$((fail + 1)); echo "FAIL stale temporary: exit $rc, $(ls -A "$T" | grep -c tmp-fit) left"
fi

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
