#!/bin/bash
# `facet fit` on hostile frame sets and configurations: FIFOs,
# symbolic links, directories and missing files anywhere in the set (D5,
# D11, D12, D13), an oversized manifest (D9), a decompression-bomb mask
# (D10), leniently decodable images, control characters and non-UTF-8 (D2,
# D13), number syntax. Every case asserts the exact outcome: one stderr line
# matching the pattern, a non-zero exit, no output left behind, within the
# time limit. Prints "N passed, N failed" last.
set -u
B=${FACET_BUILD:-build}
PY=${PYTHON:-python3}
HH="$PY tests/hostile_helper.py"
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
pass=0 fail=0
ok() { pass=$((pass + 1)); echo "ok   $*"; }
bad() { fail=$((fail + 1)); echo "FAIL $*"; }
ms() { date +%s%3N; }

python3 scripts/gen-dome-conf.py 8 32 24 300 fit.min_samples=4 >"$T/small.conf"
"$B/facet" render -c "$T/small.conf" -o "$T/good" --sigma-deg 6 >/dev/null || exit 1

# expect NAME SET PATTERN [MAX_MS] [CONF]: fails with one stderr line matching
# PATTERN (grep -E), within MAX_MS, no output or temporary left.
expect() {
	local name=$1 set=$2 pattern=$3 max=${4:-10000} conf=${5:-} out="$T/out-$1" rc lines t0 dt left
	t0=$(ms)
	timeout 20 "$B/facet" fit -i "$set" -o "$out" ${conf:+-c "$conf"} --quiet >"$T/stdout" 2>"$T/stderr"
	rc=$?
	dt=$(( $(ms) - t0 ))
	lines=$(wc -l <"$T/stderr")
	left=$(find "$T" -maxdepth 1 -name "out-$name" -o -maxdepth 1 -name ".out-$name*" | wc -l)
	if [ "$rc" -ne 0 ] && [ "$rc" -lt 124 ] && [ "$lines" -eq 1 ] && grep -qE -- "$pattern" "$T/stderr" &&
		[ "$left" -eq 0 ] && [ "$dt" -lt "$max" ] && ! grep -q $'\e' "$T/stderr"; then
		ok "$name ($dt ms): $(cat "$T/stderr")"
	else
		bad "$name: exit $rc in $dt ms (limit $max), $lines stderr lines, $left left over, expected /$pattern/:"
		sed 's/^/     /' "$T/stderr" | head -5 | cat -v
	fi
}
variant() { rm -rf "$T/$1"; cp -r "$T/good" "$T/$1"; }
frame=L3-e1000-0.png
# manifest edits through jansson-free python: set frames[i].file etc.
edit() { # SET PYTHON-EXPRESSION-ON-m
	$PY - "$T/$1/frameset.json" "$2" <<'EOF'
import json, sys
p = sys.argv[1]
m = json.load(open(p))
exec(sys.argv[2])
json.dump(m, open(p, "w"), indent=1)
EOF
}

# --- D5: blocking files --------------------------------------------------------
variant fifo; rm "$T/fifo/$frame"; mkfifo "$T/fifo/$frame"
expect fifo-frame "$T/fifo" "fifo/$frame: a FIFO, not an image file" 5000
variant fifoman; rm "$T/fifoman/frameset.json"; mkfifo "$T/fifoman/frameset.json"
expect fifo-manifest "$T/fifoman" 'fifoman/frameset.json: a FIFO, not a regular file' 5000
variant chr; rm "$T/chr/$frame"; ln -s /dev/zero "$T/chr/$frame"
expect device-symlink "$T/chr" "chr/$frame: is a symbolic link" 5000

# --- D11: symbolic links ---------------------------------------------------------
variant abs; rm "$T/abs/$frame"; ln -s "$T/good/$frame" "$T/abs/$frame"
expect symlink-absolute "$T/abs" "abs/$frame: is a symbolic link; the files of a frame set must be plain files inside its directory"
variant rel; rm "$T/rel/$frame"; ln -s "../good/$frame" "$T/rel/$frame"
expect symlink-dotdot "$T/rel" "rel/$frame: is a symbolic link"
variant inside; rm "$T/inside/$frame"; ln -s "L3-e8000-0.png" "$T/inside/$frame"
expect symlink-inside "$T/inside" "inside/$frame: is a symbolic link"
variant man; mv "$T/man/frameset.json" "$T/man-manifest.json"; ln -s "$T/man-manifest.json" "$T/man/frameset.json"
expect symlink-manifest "$T/man" 'man/frameset.json: is a symbolic link'

# --- D12: every named file is checked, lit frames beyond frames_per_exposure too --
variant extra
edit extra 'm["frames"].append({"file": "L1-e1000-9.png", "light": "L1", "exposure_us": 1000})'
expect extra-lit-frame-missing "$T/extra" 'extra/L1-e1000-9.png: No such file or directory \(frames\[[0-9]+\]\)'

# --- D13: a directory in place of a frame; "a..b.png" is a plain name ------------
variant dir; rm "$T/dir/$frame"; mkdir "$T/dir/$frame"
expect directory-frame "$T/dir" "dir/$frame: a directory, not an image file"
variant dots; mv "$T/dots/$frame" "$T/dots/a..b.png"
edit dots 'next(f for f in m["frames"] if f["file"] == "'$frame'")["file"] = "a..b.png"'
if "$B/facet" fit -i "$T/dots" -o "$T/out-dots" --quiet 2>"$T/stderr" && [ -s "$T/out-dots/report.json" ]; then
	ok "a..b.png is a plain file name: the fit succeeds"
else bad "a..b.png refused: $(cat "$T/stderr")"; fi
variant esc; edit esc 'm["frames"][0]["file"] = "x\u001b[2J.png"'
expect control-char-file-name "$T/esc" 'frames\[0\]\.file: must be a plain file name .*no control characters'
variant fmt; edit fmt 'm["format"] = "x\u001b]0;owned\u0007\nnext"'
expect control-char-format "$T/fmt" 'format: "x\\x1b\]0;owned\\x07\\x0anext", expected "facet-frameset/1"'
variant lid; edit lid 'm["frames"][0]["light"] = "L\u001b1"'
expect control-char-light "$T/lid" 'frames\[0\]\.light: not a valid light id'

# --- D2: a frame-set path that is not UTF-8 -------------------------------------
cp -r "$T/good" "$T/caf"$'\xe9'
expect non-utf8-path "$T/caf"$'\xe9' 'caf\\xe9: the frame-set path is not valid UTF-8'

# --- D9: manifest size ------------------------------------------------------------
variant huge
$PY - "$T/huge/frameset.json" <<'EOF'
import sys
with open(sys.argv[1], "w") as f:
    f.write('{"format": "facet-frameset/1", "pad": "')
    f.write("x" * (60 * 1000 * 1000))
    f.write('"}')
EOF
expect huge-manifest "$T/huge" 'huge/frameset.json: 600000[0-9]+ bytes, more than the 16777216-byte limit for a manifest' 1000

# --- D10: a mask declaring 16384 x 16384, refused from its header ----------------
$HH img png-bomb-header "$T/bomb.png" 16384 16384
sed "s#^id = demo\$#id = demo\nmask = $T/bomb.png#" "$T/small.conf" >"$T/bomb.conf"
expect mask-bomb "$T/good" "\[sample\] mask: $T/bomb.png: 16384x16384, frames are 32x24" 5000 "$T/bomb.conf"

# --- lenient decoding -----------------------------------------------------------
img_case() { # NAME KIND PATTERN
	variant "$1"; $HH img "$2" "$T/$1/$frame" 32 24
	expect "$1" "$T/$1" "$1/$frame: $3"
}
img_case png-extra-idat png-extra-data 'bad PNG: IDAT data after the end of the image'
img_case png-too-much png-too-much-data 'bad PNG: IDAT: Too much image data'
img_case tiff-palette tiff-palette-nocmap 'TIFF photometric 3 \(palette\), expected min-is-black greyscale'
img_case tiff-pages tiff-two-pages 'TIFF with 2 pages, expected one image'
img_case pgm-half pgm-maxval-255-16bit 'oversized PGM: 32x24 with maxval 255 needs 768 bytes of pixel data, the file has 1536'

# --- configuration: UTF-8, control characters, numbers ---------------------------
cfgcheck() { # NAME SED-EXPRESSION EXPECTED-RC PATTERN
	local f="$T/cfg-$1.conf" out rc
	sed "$2" "$T/small.conf" >"$f"
	out=$("$B/facet" config --check -c "$f" 2>&1); rc=$?
	if [ "$rc" -eq "$3" ] && grep -qE -- "$4" <<<"$out" && ! grep -q $'\e' <<<"$out"; then
		ok "config $1 (rc $rc): $(head -n 1 <<<"$out")"
	else bad "config $1: rc $rc, expected $3 and /$4/:"; head -n 3 <<<"$out" | cat -v; fi
}
n=$(grep -n '^id = demo$' "$T/small.conf" | cut -d: -f1)
cfgcheck latin1 's/^id = demo$/id = caf\xe9/' 1 "cfg-latin1.conf:$n: line: not valid UTF-8 \(byte 0xe9 at column 9\)"
cfgcheck escape 's/^id = demo$/id = a\x1b[2Jb/' 1 "cfg-escape.conf:$n: line: control character \(byte 0x1b at column 7\)"
cfgcheck hexfloat 's/^sigma_max_deg = 30$/sigma_max_deg = 0x1p4/' 1 "fit.sigma_max_deg: '0x1p4' is not a number"
cfgcheck hexint 's/^sigma_max_deg = 30$/sigma_max_deg = 0x10/' 1 "fit.sigma_max_deg: '0x10' is not a number"
cfgcheck subnormal 's/^extinction = 0$/extinction = 1e-320/' 0 '^configuration OK$'
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
