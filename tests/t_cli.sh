#!/bin/bash
# The command-line convention (docs/contract.md section 7), command by
# command: --help on stdout with every option described and nothing on
# stderr, --version, one-line errors naming the option, exit status 3 with
# facetd down, 4 when busy, 5 when aborted, 1 for abort when idle, --json
# parsing as JSON for every result-printing command (also on failure), the
# report's warnings printed by facet fit, progress lines when piped, and
# facet measure through a pseudo-terminal showing its progress updating.
set -u
. "$(dirname "$0")/daemon_lib.sh"

# isjson FILE [KEY=VALUE...]: FILE is one JSON object (or JSON lines with
# --lines) and the last object's keys have these values (JSON-encoded).
isjson() {
	$PY - "$@" <<'PY'
import json, sys
args = sys.argv[1:]
lines = args[0] == "--lines"
if lines:
    args = args[1:]
text = open(args[0]).read()
try:
    objs = [json.loads(l) for l in text.splitlines() if l.strip()] if lines else [json.loads(text)]
except ValueError as e:
    print("     not JSON: %s: %r" % (e, text[:200])); sys.exit(1)
if not objs or not all(isinstance(o, dict) for o in objs):
    print("     not JSON objects: %r" % text[:200]); sys.exit(1)
o = objs[-1]
for kv in args[1:]:
    k, v = kv.split("=", 1)
    d = o
    for part in k.split("."):
        d = d.get(part) if isinstance(d, dict) else None
    if json.dumps(d) != v:
        print("     %s = %s, want %s" % (k, json.dumps(d), v)); sys.exit(1)
PY
}

# --- help and version, every subcommand ---------------------------------
helpcheck() { # words...
	local name="$*" out=$T/help.out err=$T/help.err rc
	"$FACET" "$@" --help >"$out" 2>"$err"; rc=$?
	check "facet $name --help: exit 0, stdout, empty stderr (rc $rc)" \
		[ $rc -eq 0 -a -s "$out" -a ! -s "$err" ]
	# Every --option of the usage lines is described in the option list.
	check "  every option of 'facet $name' described" $PY - "$out" <<'PY'
import re, sys
text = open(sys.argv[1]).read()
usage = text.split("\n\n")[0]
described = set(re.findall(r"^\s+(?:-\w, )?(--[\w-]+)", text, re.M))
missing = [o for o in set(re.findall(r"(--[\w-]+)", usage)) if o not in described]
if missing or "--help" not in described or "--version" not in described:
    print("     not described: %s" % missing); sys.exit(1)
PY
	"$FACET" "$@" --version >"$out" 2>"$err"; rc=$?
	check "facet $name --version: 'facet 0.1' (rc $rc)" [ $rc -eq 0 -a "$(cat "$out")" = "facet 0.1" -a ! -s "$err" ]
}
for c in eval render fit record measure status abort lights reload config \
	"calibrate camera" "calibrate pose" "calibrate lights" "calibrate intensity"; do
	# shellcheck disable=SC2086
	helpcheck $c
done
for top_help in --help help; do
	"$FACET" $top_help >"$T/o" 2>"$T/e"; rc=$?
	check "facet $top_help lists every command (rc $rc)" rc_and $rc 0 \
		grep -qE '^  reload ' "$T/o"
done
"$FACET" calibrate --help >"$T/o" 2>"$T/e"; rc=$?
check "facet calibrate --help: the four targets on stdout" rc_and $rc 0 [ "$(grep -cE '^  (camera|pose|lights|intensity) ' "$T/o")" -eq 4 -a ! -s "$T/e" ]
"$FACET" --version >"$T/o" 2>&1
check "facet --version" [ "$(cat "$T/o")" = "facet 0.1" ]

# --- usage errors: one line naming the option, exit 2 -------------------
usage_err() { # pattern args...
	local pat=$1; shift
	"$FACET" "$@" >"$T/o" 2>"$T/e"; local rc=$?
	check "facet $*: exit 2, one line matching '$pat' (rc $rc: $(head -c 120 "$T/e"))" \
		[ $rc -eq 2 -a "$(wc -l <"$T/e")" -eq 1 ] && grep -qE "$pat" "$T/e"
}
usage_err "^facet render: --kd: not a finite number: 'x'" render -o "$T/x" --kd x
usage_err "^facet eval: --sigma-deg: not a finite number" eval --sigma-deg abc
usage_err "^facet fit: unknown option '--bogus'" fit --bogus
usage_err "^facet fit: option '--input' needs a value" fit --input
usage_err "^facet record: -o DIR is required" record -c x.conf
usage_err "^facet: unknown command 'frobnicate'" frobnicate
usage_err "^facet calibrate camera: --square 'q': must be a number" calibrate camera --square q
usage_err "^facet lights: one light at a time" lights L1 L2
"$FACET" render -o "$T/x" --kd x --json >"$T/o" 2>/dev/null; rc=$?
check "usage error with --json: the error object on stdout (rc $rc)" rc_and $rc 2 \
	isjson "$T/o" ok=false exit=2

# --- facetd down: exit 3, also as JSON ----------------------------------
for c in measure status abort lights reload; do
	"$FACET" $c --socket "$T/nothere.sock" >"$T/o" 2>"$T/e"; rc=$?
	check "facet $c, facetd down: exit 3, one line (rc $rc)" \
		[ $rc -eq 3 -a "$(wc -l <"$T/e")" -eq 1 -a ! -s "$T/o" ]
	"$FACET" $c --socket "$T/nothere.sock" --json >"$T/o" 2>/dev/null; rc=$?
	check "  --json: {ok:false, exit:3} on stdout" rc_and $rc 3 isjson "$T/o" ok=false exit=3
done

# --- commands without the daemon: --json results --------------------------
R=$T/render
mkdir -p "$R"
"$FACET" render -c "$top/config/examples/replay.conf" -o "$R/set" --sigma-regions 3,6,10,16 \
	--noise --json >"$T/render.json" 2>"$T/render.err"; rc=$?
check "render --json (rc $rc)" rc_and $rc 0 isjson "$T/render.json" ok=true frames=82
check "  progress as JSON lines on stderr" isjson --lines "$T/render.err" stage='"render"' total=82
"$FACET" fit -i "$R/set" -o "$R/res" >"$T/fit.out" 2>"$T/fit.err"; rc=$?
nwarn=$($PY -c 'import json,sys; print(len(json.load(open(sys.argv[1]))["warnings"]))' "$R/res/report.json")
check "fit: its report has warnings ($nwarn)" [ $rc -eq 0 -a "$nwarn" -ge 1 ]
check "  facet fit prints every one of them" $PY - "$R/res/report.json" "$T/fit.err" <<'PY'
import json, sys
want = ["facet fit: warning: " + w for w in json.load(open(sys.argv[1]))["warnings"]]
got = [l for l in open(sys.argv[2]).read().splitlines() if ": warning: " in l]
if got != want:
    print("     got %r\n     want %r" % (got, want)); sys.exit(1)
PY
check "  progress stages merge, fit, write on stderr" \
	[ "$(grep -vF ': warning: ' "$T/fit.err" | tr '\n' ' ')" = "facet fit: merge facet fit: fit facet fit: write " ]
"$FACET" fit -i "$R/set" -o "$R/res2" --json >"$T/fit.json" 2>"$T/fit2.err"; rc=$?
check "fit --json: result with the warnings array (rc $rc)" rc_and $rc 0 \
	isjson "$T/fit.json" ok=true warnings="$($PY -c 'import json,sys; print(json.dumps(json.load(open(sys.argv[1]))["warnings"]))' "$R/res/report.json")"
check "  progress as JSON lines on stderr" isjson --lines <(grep -vF ': warning: ' "$T/fit2.err") stage='"write"'
"$FACET" fit -i "$T/nothere" -o "$R/res3" --json >"$T/o" 2>"$T/e"; rc=$?
check "fit --json of a missing set: error object, exit 1, one line on stderr" rc_and $rc 1 \
	isjson "$T/o" ok=false exit=1
check "  no result directory" [ ! -e "$R/res3" ]
printf '0 0 1 0 0 1 0 0 1 1 1\n0.3 0 1 -0.3 0 1 0 0 1 1 1\n' | "$FACET" eval --json >"$T/o"; rc=$?
check "eval --json: one object per line (rc $rc)" rc_and $rc 0 isjson --lines "$T/o"
check "  two lines" [ "$(wc -l <"$T/o")" -eq 2 ]
"$FACET" config --check -c "$top/config/examples/replay.conf" --json >"$T/o"; rc=$?
check "config --check --json (rc $rc)" rc_and $rc 0 isjson "$T/o" ok=true
printf '[camera]\nbogus = 1\n' >"$T/bad.conf"
"$FACET" config --check -c "$T/bad.conf" --json >"$T/o" 2>/dev/null; rc=$?
check "config --check --json of a bad file: the errors array (rc $rc)" rc_and $rc 1 \
	$PY -c 'import json,sys; o=json.load(open(sys.argv[1])); sys.exit(not (o["ok"] is False and len(o["errors"]) >= 2))' "$T/o"
python3 "$top/scripts/gen-dome-conf.py" 8 64 48 300 fit.min_samples=4 >"$T/dome.conf"
"$FACET" render -c "$T/dome.conf" -o "$T/card" --sigma-deg 6 --kd 400000 --ks 0 >/dev/null 2>&1
"$FACET" calibrate intensity -c "$T/dome.conf" "$T/card" --json >"$T/o" 2>"$T/e"; rc=$?
check "calibrate intensity --json: the snippet's groups (rc $rc)" rc_and $rc 0 \
	$PY -c 'import json,sys; o=json.load(open(sys.argv[1])); sys.exit(not (o["ok"] and float(o["groups"]["light L1"]["intensity"]) == 1.0 and len(o["groups"]) == 8))' "$T/o"
check "  the findings on stderr" grep -q '^light L2: intensity' "$T/e"

# --- the daemon: busy, aborted, JSON replies ------------------------------
gen big 400 300 9 || { echo "generator failed"; exit 1; }
conf big facet.conf
# 60 ms LED settling per frame: a measurement lasts long enough (~2 s) to
# be seen in progress.
sed -i 's/^settle_ms = .*/settle_ms = 60/' "$T/big/facet.conf"
S=$T/big/facetd.sock
start big facet.conf || exit 1
wait_state "$S" idle
"$FACET" record -c "$T/big/facet.conf" -o "$T/rec" --fit --json >"$T/o" 2>"$T/e"; rc=$?
check "record --fit --json: counters and the fit's result (rc $rc)" rc_and $rc 0 \
	isjson "$T/o" ok=true result.ok=true
check "  stages as JSON lines on stderr: record, merge, fit, write" [ "$(grep -vF ': warning: ' "$T/e" |
	$PY -c 'import json,sys; s=[json.loads(l)["stage"] for l in sys.stdin]; print(" ".join(x for i, x in enumerate(s) if i == 0 or s[i-1] != x))')" = "record merge fit write" ]
"$FACET" status --json --socket "$S" >"$T/o"; rc=$?
check "status --json" rc_and $rc 0 isjson "$T/o" ok=true state='"idle"'
"$FACET" lights --json --socket "$S" >"$T/o"; rc=$?
check "lights --json" rc_and $rc 0 isjson "$T/o" ok=true
"$FACET" reload --json --socket "$S" >"$T/o"; rc=$?
check "reload --json" rc_and $rc 0 isjson "$T/o" ok=true applied='"now"'
wait_state "$S" idle
"$FACET" abort --socket "$S" >"$T/o" 2>"$T/e"; rc=$?
check "abort when idle: exit 1, 'no measurement running' (rc $rc)" rc_and $rc 1 grep -q "no measurement running" "$T/e"
"$FACET" abort --json --socket "$S" >"$T/o" 2>/dev/null; rc=$?
check "  --json: error object" rc_and $rc 1 isjson "$T/o" ok=false exit=1

"$FACET" measure --no-wait --json --sample NW --socket "$S" >"$T/o"; rc=$?
check "measure --no-wait --json" rc_and $rc 0 isjson "$T/o" ok=true state='"measuring"'
"$FACET" measure --sample B2 --socket "$S" >"$T/o" 2>"$T/e"; rc=$?
check "measure while one runs: exit 4, 'busy' (rc $rc)" rc_and $rc 4 grep -q "^facet measure: busy: measurement" "$T/e"
"$FACET" measure --json --socket "$S" >"$T/o" 2>/dev/null; rc=$?
check "  --json: the daemon's refusal with exit 4" rc_and $rc 4 isjson "$T/o" ok=false exit=4
"$FACET" lights L1 --socket "$S" >"$T/o" 2>"$T/e"; rc=$?
check "lights during a measurement: exit 4 (rc $rc)" rc_and $rc 4 grep -q "busy" "$T/e"
"$FACET" status --socket "$S" >"$T/o"
check "status names the running stage" grep -qE '^measuring: +[0-9]+ \(sample NW\): (record|merge|fit|write)' "$T/o"
for _ in $(seq 200); do
	[ "$("$FACET" status --json --socket "$S" | jget last.sample)" = NW ] && break; sleep 0.05
done

"$FACET" measure --sample AB --json --socket "$S" >"$T/ab.json" 2>/dev/null &
mpid=$!
for _ in $(seq 200); do
	grep -qE '"state":"(measuring|fitting)"' <("$FACET" status --json --socket "$S") && break; sleep 0.01
done
"$FACET" abort --json --socket "$S" >"$T/o"; rc=$?
check "abort while one runs: exit 0, aborted:true" rc_and $rc 0 isjson "$T/o" ok=true aborted=true
wait $mpid; rc=$?
check "the aborted measure: exit 5 (rc $rc)" [ $rc -eq 5 ]
check "  --json: the refusal, result.aborted true" isjson "$T/ab.json" ok=false exit=5 result.aborted=true

"$FACET" measure --sample J1 --json --socket "$S" >"$T/j1.json" 2>"$T/j1.err"; rc=$?
check "measure --json: the result with its warnings (rc $rc)" rc_and $rc 0 \
	$PY -c 'import json,sys; o=json.load(open(sys.argv[1])); r=o["result"]; sys.exit(not (o["ok"] and r["ok"] and isinstance(r["warnings"], list) and r["path"]))' "$T/j1.json"
check "  progress as JSON lines on stderr, ending at write" isjson --lines <(grep -v ': warning: ' "$T/j1.err") stage='"write"'

# Through a pseudo-terminal: the progress line is rewritten in place.
$PY "$top/tests/pty_run.py" "$T/pty.out" "$FACET" measure --sample PTY --socket "$S"
rc=$?
check "facet measure on a terminal (pty): exit 0 (rc $rc)" [ $rc -eq 0 ]
check "  its progress line updates in place (several percentages, rising)" $PY - "$T/pty.out" <<'PY'
import re, sys
text = open(sys.argv[1], "rb").read().decode("utf-8", "replace")
frames = [f for f in text.split("\r") if re.search(r"\d+%", f)]
pcts = [int(re.search(r"(\d+)%", f).group(1)) for f in frames]
stages = set(re.findall(r"\x1b\[K(record|merge|fit|write)\s", text))
print("     %d updates, %s, stages %s" % (len(pcts), pcts[:12], sorted(stages)))
sys.exit(not (len(set(pcts)) >= 3 and pcts == sorted(pcts) and len(stages) >= 2
              and "measurement" in text and "(sample PTY)" in text))
PY
stop "$dpid"
finish
