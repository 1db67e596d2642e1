#!/bin/bash
# `facet eval` against the independent numpy implementation of SPEC §2
# (tests/ref/ts_reference.py) on random geometries, dielectric and
# conductor, plus its error handling. Prints "N passed, N failed" last.
set -u
top=$(cd "$(dirname "$0")/.." && pwd)
build=${FACET_BUILD:-$top/build}
facet="$build/facet"
ref="$top/tests/ref/ts_reference.py"

if [ ! -x "$facet" ]; then
	echo "skip: $facet not built"
	exit 77
fi
py=
for cand in python3 /usr/bin/python3; do
	if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import numpy' 2>/dev/null; then
		py=$cand
		break
	fi
done
if [ -z "$py" ]; then
	echo "skip: no python3 with numpy (Debian: python3-numpy)"
	exit 77
fi

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
pass=0 fail=0
ok() { pass=$((pass + 1)); echo "ok   $1"; }
ko() { fail=$((fail + 1)); echo "FAIL $1"; }

# name seed count options...
compare_case() {
	local name=$1 seed=$2 count=$3
	shift 3
	"$py" "$ref" gen --seed "$seed" --count "$count" >"$tmp/geom" || { ko "$name: gen"; return; }
	if ! "$facet" eval "$@" <"$tmp/geom" >"$tmp/c.out" 2>"$tmp/c.err"; then
		ko "$name: facet eval failed: $(head -n 1 "$tmp/c.err")"
		return
	fi
	"$py" "$ref" eval "$@" <"$tmp/geom" >"$tmp/py.out" || { ko "$name: reference"; return; }
	if "$py" "$ref" compare "$tmp/c.out" "$tmp/py.out" --rel 1e-8 >"$tmp/cmp"; then
		ok "$name: $(cat "$tmp/cmp")"
	else
		ko "$name: $(cat "$tmp/cmp")"
	fi
}

compare_case "glass sigma 5 (defaults)" 1 600
compare_case "glass sigma 0.5" 2 600 --sigma-deg 0.5 --kd 0.2 --ks 3
compare_case "water sigma 30" 3 600 --sigma-deg 30 --eta-n 1.33 --kd 0.01 --ks 10
compare_case "high index sigma 12" 4 600 --sigma-deg 12 --eta-n 2.4 --ks 0.5
compare_case "aluminium sigma 3" 5 600 --sigma-deg 3 --eta-n 1.2 --eta-k 4 --kd 0.05
compare_case "gold sigma 8" 6 600 --sigma-deg 8 --eta-n 0.47 --eta-k 2.4
compare_case "steel sigma 20" 7 600 --sigma-deg 20 --eta-n 2.9 --eta-k 3.0 --kd 0
compare_case "silver sigma 1.5" 8 600 --sigma-deg 1.5 --eta-n 0.15 --eta-k 3.6

# --- known values ---------------------------------------------------------
# Normal geometry l = v = n: F = ((n-1)/(n+1))^2 = 0.04, G = 1, alpha = 0,
# Id = cam E kd, Is = cam E ks c F / 4.
out=$(echo "0 0 1  0 0 2  0 0 3  1 1" | "$facet" eval --sigma-deg 5)
if "$py" - "$out" <<'EOF'
import math, sys
I, Id, Is, F, G, a, c = map(float, sys.argv[1].split())
s = 5 * math.pi / 180
cw = 1 / (s * math.sqrt(math.pi / 2) * math.erf(math.pi / (2 * math.sqrt(2) * s)))
want = [1 + cw * 0.04 / 4, 1, cw * 0.04 / 4, 0.04, 1, 0, cw]
got = [I, Id, Is, F, G, a, c]
sys.exit(0 if all(abs(g - w) <= 1e-14 * max(1, abs(w)) for g, w in zip(got, want)) else 1)
EOF
then ok "normal geometry closed form"; else ko "normal geometry closed form: $out"; fi

# blank and comment lines are skipped; the camera below the horizon gives I = 0
out=$(printf '# header\n\n   \n1 0 1 0 0 1 0 0 1 1 1\n0 0 1 1 0 -1 0 0 1 1 1\n' | "$facet" eval)
n=$(echo "$out" | wc -l)
first=$(echo "$out" | sed -n 2p | awk '{print $1, $2, $3}')
if [ "$n" -eq 2 ] && [ "$first" = "0 0 0" ]; then ok "comments skipped, n.v <= 0 -> I = 0"
else ko "comments skipped, n.v <= 0 -> I = 0: $out"; fi

# light below the horizon: I = 0
out=$(echo "1 0 -0.5 0 0 1 0 0 1 1 1" | "$facet" eval | awk '{print $1}')
if [ "$out" = "0" ]; then ok "n.l <= 0 -> I = 0"; else ko "n.l <= 0 -> I = 0: $out"; fi

# --- errors -----------------------------------------------------------------
expect_fail() { # name want_rc want_stderr_regex command...
	local name=$1 want=$2 re=$3
	shift 3
	"$@" >"$tmp/o" 2>"$tmp/e"
	local rc=$?
	local lines
	lines=$(grep -c . "$tmp/e")
	if [ "$rc" -eq "$want" ] && grep -qE "$re" "$tmp/e" && { [ "$want" -eq 2 ] || [ "$lines" -eq 1 ]; }; then
		ok "$name"
	else
		ko "$name (rc $rc, stderr: $(head -n 2 "$tmp/e" | tr '\n' '|'))"
	fi
}
printf '1 0 1 0 0 1 0 0 1 1 1\n\n1 0 1 0 0 1 0 0 1 1\n' >"$tmp/short"
expect_fail "10 numbers" 1 '^facet eval: stdin:3: expected 11 numbers$' \
	sh -c "'$facet' eval <'$tmp/short'"
printf '1 0 1 0 0 1 0 0 1 1 1 7\n' >"$tmp/long"
expect_fail "12 numbers" 1 '^facet eval: stdin:1: expected 11 numbers$' \
	sh -c "'$facet' eval <'$tmp/long'"
printf '1 0 1 0 0 1 0 0 1 1 x\n' >"$tmp/word"
expect_fail "not a number" 1 '^facet eval: stdin:1: expected 11 numbers$' \
	sh -c "'$facet' eval <'$tmp/word'"
printf '1 0 1 0 0 1 0 0 nan 1 1\n' >"$tmp/nan"
expect_fail "nan" 1 '^facet eval: stdin:1: expected 11 numbers$' \
	sh -c "'$facet' eval <'$tmp/nan'"
printf '0 0 0 0 0 1 0 0 1 1 1\n' >"$tmp/zero"
expect_fail "zero vector" 1 '^facet eval: stdin:1: zero-length' \
	sh -c "'$facet' eval <'$tmp/zero'"
expect_fail "bad sigma" 2 'usage' "$facet" eval --sigma-deg abc
expect_fail "negative sigma" 2 'usage' "$facet" eval --sigma-deg -1
expect_fail "negative eta-k" 2 'usage' "$facet" eval --eta-k -0.1
expect_fail "unknown option" 2 'usage' "$facet" eval --bogus 1
expect_fail "missing value" 2 'usage' "$facet" eval --kd

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
