#!/bin/bash
# The measurement archive and self-describing results (SPEC §6, §9):
# facetd in replay mode writes a row for every measurement it starts (done
# and aborted here), `facet history`/`facet show` read them through facetd
# and, with facetd stopped, directly from the database; rows survive a
# restart, ids continue, retention marks rows pruned. Each result names only
# paths that exist, is group-readable, and its maps and frames describe
# themselves (TIFF ImageDescription/Software/DateTime via tifffile, PNG sBIT).
set -u
. "$(dirname "$0")/daemon_lib.sh"

gen a 64 48 6 || { echo "generator failed"; exit 1; }
S=$T/a/facetd.sock
conf a facet.conf '\n'
# A 100 ms frame period: a measurement (9 frames) lasts long enough to be aborted.
sed -i 's|^device = frames|device = frames?period_ms=100|; s|^save_frames = true|save_frames = true\nkeep_last = 3|' "$T/a/facet.conf"
start a facet.conf || exit 1
apid=$dpid
wait_state "$S" idle
for s in S1 S2 S1; do "$FACET" measure --sample $s --socket "$S" >/dev/null; done
id=$("$FACET" measure --no-wait --json --sample AB --socket "$S" | jget id)
sleep 0.15
"$FACET" abort --socket "$S" >/dev/null
for _ in $(seq 100); do
	[ "$("$FACET" status --json --socket "$S" | jget last.id)" = "$id" ] && break; sleep 0.02
done

h=$("$FACET" history --json --socket "$S"); rc=$?
check "history --json through facetd (rc $rc)" [ $rc -eq 0 ]
check "  four rows, newest first: 4 3 2 1" [ "$(echo "$h" | $PY -c 'import json,sys; print(*[m["id"] for m in json.load(sys.stdin)["measurements"]])')" = "4 3 2 1" ]
check "  the aborted one is a row too" [ "$(echo "$h" | jget measurements.0.state)" = aborted ]
check "  with its reason" [ "$(echo "$h" | jget measurements.0.error)" = aborted ]
check "  done rows carry the sigma median (6 deg rendered)" \
	$PY -c "import sys; sys.exit(abs(float('$(echo "$h" | jget measurements.1.sigma_alpha_deg_median)') - 6) > 0.06)"
check "  and their result path" [ -d "$(echo "$h" | jget measurements.1.path)" ]
n=$("$FACET" history --json --sample S1 --socket "$S" | $PY -c 'import json,sys; print(len(json.load(sys.stdin)["measurements"]))')
check "history --sample S1: 2 rows ($n)" [ "$n" = 2 ]
n=$("$FACET" history --json --limit 1 --socket "$S" | $PY -c 'import json,sys; print(len(json.load(sys.stdin)["measurements"]))')
check "history --limit 1: 1 row ($n)" [ "$n" = 1 ]
n=$("$FACET" history --json --since 2999-01-01 --socket "$S" | $PY -c 'import json,sys; print(len(json.load(sys.stdin)["measurements"]))')
check "history --since a future day: none ($n)" [ "$n" = 0 ]
human=$("$FACET" history --socket "$S")
check "human history: a header and four rows" [ "$(echo "$human" | wc -l)" -eq 5 ]
check "  naming sample and state" grep -qE '^ +3 +[0-9T:.-]+Z +S1 +done +6\.0' <<<"$human"
sh=$("$FACET" show 2 --json --socket "$S"); rc=$?
check "show 2 --json (rc $rc): sample S2 with its files" \
	[ $rc -eq 0 -a "$(echo "$sh" | jget sample)" = S2 -a "$(echo "$sh" | $PY -c 'import json,sys; f=json.load(sys.stdin)["files"]; print("report.json" in f and "sigma_alpha.tiff" in f and "frames" in f)')" = True ]
check "  and its report" [ "$(echo "$sh" | jget report.sample_id)" = S2 ]
err=$("$FACET" show 99 --socket "$S" 2>&1); rc=$?
check "show of an unknown id: exit 1, one line (rc $rc)" rc_and "$rc" 1 grep -q '^facet show: no measurement 99' <<<"$err"
"$FACET" history --since yesterday --socket "$S" >/dev/null 2>&1; rc=$?
check "history --since with a bad time: usage error (rc $rc)" [ $rc -eq 2 ]
"$FACET" history --limit 0 --socket "$S" >/dev/null 2>&1; rc=$?
check "history --limit 0: usage error (rc $rc)" [ $rc -eq 2 ]
check "history --help: exit 0" "$FACET" history --help >/dev/null
r=$($H req "$S" '{"cmd":"history","limit":"x"}')
check "protocol: a bad limit is an error reply" [ "$(echo "$r" | jget ok)" = false ]

# --- self-describing results ----------------------------------------------
res=$(echo "$h" | jget measurements.1.path)
mode=$(stat -c %a "$res")
check "result directory group-readable, not 0700 ($mode)" [ $(( 8#$mode & 8#050 )) -eq $(( 8#050 )) ]
paths=$($PY - "$res" <<'EOF'
import json, os, sys
res = sys.argv[1]
rep = json.load(open(os.path.join(res, "report.json")))
bad, seen = [], 0
def walk(v, key=""):
    global seen
    if isinstance(v, dict):
        for k, x in v.items(): walk(x, k)
    elif isinstance(v, list):
        for x in v: walk(x, key)
    elif isinstance(v, str) and (v.startswith("/") or key in ("frameset", "config_path") or
                                 v in rep.get("files", {}).values()):
        seen += 1
        if not os.path.exists(v if v.startswith("/") else os.path.join(res, v)):
            bad.append(v)
walk(rep)
print(seen, len(bad), *bad)
EOF
)
check "report.json: every path string exists ($paths)" re "$paths" '^[0-9]+ 0$'
check "  frameset is the kept frame set" [ "$($PY -c 'import json,sys; print(json.load(open(sys.argv[1]))["frameset"])' "$res/report.json")" = frames ]
check "  names facet's version, camera and exposures" $PY -c '
import json, sys
r = json.load(open(sys.argv[1]))
assert r["facet_version"] and r["camera"]["driver"] == "replay" and r["camera"]["exposures_us"] == [10000.0]
assert r["camera"]["description"].startswith("replay")' "$res/report.json"
check "  config_hash is the SHA-256 of the facet.conf dump in the result" $PY -c '
import hashlib, json, sys, os
r = json.load(open(os.path.join(sys.argv[1], "report.json")))
assert r["config_hash"] == hashlib.sha256(open(os.path.join(sys.argv[1], "facet.conf"), "rb").read()).hexdigest()' "$res"
tif=$($PY - "$res/sigma_alpha.tiff" <<'EOF' 2>&1
import json, sys
import tifffile
with tifffile.TiffFile(sys.argv[1]) as t:
    p = t.pages[0]
    d = json.loads(p.description)
    a = p.asarray()
    print(d["quantity"], d["unit"], p.software.split()[0], "DateTime" in p.tags, a.dtype, a.shape)
EOF
)
check "sigma_alpha.tiff via tifffile: quantity, unit rad, Software, DateTime ($tif)" [ "$tif" = "sigma_alpha rad facet True float32 (48, 64)" ]
sbit=$($PY - "$res/frames" <<'EOF'
import glob, struct, sys
n = bad = 0
for f in sorted(glob.glob(sys.argv[1] + "/*.png")):
    b = open(f, "rb").read()
    i, sb = 8, None
    while i < len(b):
        ln, typ = struct.unpack(">I4s", b[i:i + 8])
        if typ == b"sBIT": sb = b[i + 8]
        i += 12 + ln
    n += 1; bad += sb != 12
print(n, bad)
EOF
)
check "frame PNGs carry sBIT = 12 (frames, wrong: $sbit)" re "$sbit" '^[1-9][0-9]* 0$'

# --- facetd stopped: the database read directly -----------------------------
stop $apid
h2=$("$FACET" history --json -c "$T/a/facet.conf"); rc=$?
check "facetd down: history -c FILE reads the database (rc $rc)" [ $rc -eq 0 ]
check "  the same four rows" [ "$(echo "$h2" | $PY -c 'import json,sys; print(*[m["id"] for m in json.load(sys.stdin)["measurements"]])')" = "4 3 2 1" ]
check "  show works too" [ "$("$FACET" show 3 --json -c "$T/a/facet.conf" | jget sample)" = S1 ]
check "  --database PATH names the file" [ "$("$FACET" show 1 --json --socket "$T/none.sock" --database "$T/a/results/facet.db" | jget state)" = done ]
"$FACET" history --socket "$T/none.sock" --database "$T/none.db" >/dev/null 2>&1; rc=$?
check "  neither facetd nor a database: exit 3 (rc $rc)" [ $rc -eq 3 ]

# --- restart: rows kept, ids continue, retention marks rows pruned -----------
# (under umask 077 this time: result directories are still 0750)
old_umask=$(umask); umask 077
start a facet.conf || exit 1
apid=$dpid
umask "$old_umask"
wait_state "$S" idle
j=$("$FACET" measure --json --sample S3 --socket "$S")
check "umask 077: the result directory is 0750 ($(stat -c %a "$(echo "$j" | jget result.path)"))" \
	[ "$(stat -c %a "$(echo "$j" | jget result.path)")" = 750 ]
check "after a restart the next id is 5 ($(echo "$j" | jget id))" [ "$(echo "$j" | jget id)" = 5 ]
h3=$("$FACET" history --json --socket "$S")
check "  history lists all five" [ "$(echo "$h3" | $PY -c 'import json,sys; print(*[m["id"] for m in json.load(sys.stdin)["measurements"]])')" = "5 4 3 2 1" ]
p1=$("$FACET" show 1 --json --socket "$S")
check "keep_last = 3: measurement 1 pruned, its row kept" [ "$(echo "$p1" | jget pruned)" = true ]
check "  its directory gone" [ ! -e "$(echo "$p1" | jget path)" ]
check "  show lists no files for it" [ "$(echo "$p1" | jget files)" = "[]" ]
check "  measurement 2 is kept" [ "$("$FACET" show 2 --json --socket "$S" | jget pruned)" = false ]
stop $apid
finish
