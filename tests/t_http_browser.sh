#!/bin/bash
# The web page in a real browser: headless Chromium (Debian chromium +
# chromium-driver + python3-selenium) against a replay facetd on
# 127.0.0.1 — live view, LEDs, overlay, measure with progress, result,
# history, the token prompt. Screenshots in $FACET_SHOTS (default
# build/browser-shots).
. "$(dirname "$0")/daemon_lib.sh"
for x in /usr/bin/chromium /usr/bin/chromedriver; do
	[ -x "$x" ] || { echo "SKIP: $x not installed (chromium, chromium-driver)"; exit 77; }
done
$PY -c 'import selenium' 2>/dev/null || { echo "SKIP: no python3-selenium"; exit 77; }
shots=${FACET_SHOTS:-$B/browser-shots}
rm -rf "$shots"

gen b 640 480 8
p1=$(free_port)
http_conf b f.conf "$p1"
# Highlights at about 2500 DN: a saturation level below them gives the
# overlay something to paint.
sed -i 's/^bit_depth = 12$/bit_depth = 12\nsaturation = 2000/' "$T/b/f.conf"
# A camera with a frame period, as on a bench: the measurement lasts long
# enough for the page to show its progress (without one it ends in a few
# polls of the page).
sed -i 's|^device = frames$|device = frames?period_ms=100|' "$T/b/f.conf"
start b f.conf || exit 1
p2=$(free_port)
tok=browser-test-token-0123456789
printf '%s\n' "$tok" >"$T/b/token"
mkdir -p "$T/t"
cp -r "$T/b/frames" "$T/t/frames"; cp "$T/b/bench.inc" "$T/t/"
sed -e "s|$T/b/facetd.sock|$T/t/facetd.sock|; s|$T/b/results|$T/t/results|; s|:$p1|:$p2|" "$T/b/f.conf" >"$T/t/f.conf"
printf 'token_file = %s\n' "$T/b/token" >>"$T/t/f.conf"
start t f.conf || exit 1

CHROME_PROFILE=$T/chrome timeout 300 $PY "$top/tests/browser/page_test.py" "http://127.0.0.1:$p1/" "$shots" \
	"bench-S1" "http://127.0.0.1:$p2/" "$tok" | tee "$T/out"
rc=${PIPESTATUS[0]}
[ "$rc" -eq 0 ] || { tail -n 5 "$T"/t/facetd.log; grep -A6 "^.http" "$T"/t/f.conf; }
pass=$((pass + $(grep -c '^ok ' "$T/out"))); fail=$((fail + $(grep -c '^FAIL ' "$T/out")))
check "browser test ran to the end (exit $rc)" [ "$rc" -eq 0 ] || tail -n 20 "$T"/*/facetd.log
for p in "${pids[@]}"; do stop "$p"; done
n=$(ls "$shots"/*.png 2>/dev/null | wc -l)
check "screenshots saved in $shots ($n)" [ "$n" -ge 5 ]
finish
