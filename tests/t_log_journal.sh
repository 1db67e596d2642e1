#!/bin/bash
# facetd's journald-native logging: with JOURNAL_STREAM naming
# its stderr (as systemd sets it), facetd sends native journal entries with
# sd_journal_send() to /run/systemd/journal/socket. The test runs in a
# private mount namespace with a tmpfs over /run, listens on that socket
# itself (tests/journal_listen.py), runs one measurement and one abort, and
# checks the structured fields: FACET_MEASUREMENT, FACET_SAMPLE,
# FACET_STAGE, FACET_RESULT and the MESSAGE_IDs of start/finish/abort.
# Without JOURNAL_STREAM the same facetd writes "<N>" lines to a file and
# timestamped lines without "<N>" on a terminal.
set -u
if [ "${FACET_JOURNAL_INNER:-}" != 1 ]; then
	if ! unshare -m --propagation private true 2>/dev/null; then
		echo "SKIP: cannot make a private mount namespace (unshare -m needs root or user namespaces)"
		exit 77
	fi
	FACET_JOURNAL_INNER=1 exec unshare -m --propagation private "$BASH" "$0" "$@"
fi
. "$(dirname "$0")/daemon_lib.sh"

mount -t tmpfs tmpfs /run || { echo "SKIP: cannot mount a tmpfs on /run"; exit 77; }
mkdir -p /run/systemd/journal
J=$T/journal.txt
$PY "$top/tests/journal_listen.py" /run/systemd/journal/socket "$J" &
lpid=$!
pids+=("$lpid")
for _ in $(seq 100); do [ -S /run/systemd/journal/socket ] && break; sleep 0.05; done

gen j 64 48 6 || { echo "generator failed"; exit 1; }
conf j facet.conf
sed -i 's/^settle_ms = .*/settle_ms = 40/' "$T/j/facet.conf"
: >"$T/j/facetd.log"
JOURNAL_STREAM=$(stat -c '%d:%i' "$T/j/facetd.log")
export JOURNAL_STREAM
start j facet.conf || exit 1
S=$T/j/facetd.sock
wait_state "$S" idle
"$FACET" measure --sample JS1 --socket "$S" >"$T/m.txt" 2>&1; rc=$?
check "a measurement under the journal (rc $rc)" [ $rc -eq 0 ]
res=$(ls -d "$T"/j/results/*-JS1)
"$FACET" measure --sample JAB --socket "$S" >/dev/null 2>&1 &
mpid=$!
for _ in $(seq 200); do
	grep -qE '"state":"(measuring|fitting)"' <("$FACET" status --json --socket "$S") && break; sleep 0.01
done
"$FACET" abort --socket "$S" >/dev/null
wait $mpid
stop "$dpid"
unset JOURNAL_STREAM
sleep 0.2
kill "$lpid" 2>/dev/null; wait "$lpid" 2>/dev/null

echo "     journal capture: $(wc -l <"$J") entries"
check "nothing on stderr: every line went to the journal" [ ! -s "$T/j/facetd.log" ]
check "the capture shows the structured fields" $PY - "$J" "$res" <<'PY'
import json, sys
entries = [json.loads(l) for l in open(sys.argv[1])]
res = sys.argv[2]
def find(**kv):
    return [e for e in entries if all(e.get(k) == v for k, v in kv.items())]
ok = True
def need(what, hits):
    global ok
    print("     %-44s %s" % (what, "ok" if hits else "MISSING"))
    ok = ok and bool(hits)
    return hits
start = need("start: MESSAGE_ID, FACET_SAMPLE=JS1, stage record",
             find(MESSAGE_ID="c7fe04420812485ea0f1854ba3fa007d", FACET_SAMPLE="JS1", FACET_STAGE="record"))
mid = start[0]["FACET_MEASUREMENT"] if start else None
# The merge runs during the recording (frames go straight into it).
for st in ("fit", "write"):
    need("stage %s with FACET_MEASUREMENT=%s" % (st, mid),
         find(MESSAGE_ID="36d570f838dd47638a9a5c5787e4a56c", FACET_MEASUREMENT=mid, FACET_STAGE=st))
fin = need("finish: MESSAGE_ID, FACET_RESULT=<result dir>",
           find(MESSAGE_ID="0f019772b9614c11901d1a574829a835", FACET_MEASUREMENT=mid,
                FACET_SAMPLE="JS1", FACET_STAGE="done", FACET_RESULT=res))
need("abort: MESSAGE_ID, FACET_SAMPLE=JAB, stage aborted",
     find(MESSAGE_ID="e0981004829148c2bdfc1de22953ccb2", FACET_SAMPLE="JAB", FACET_STAGE="aborted"))
need("every entry: SYSLOG_IDENTIFIER=facetd and a PRIORITY",
     all(e.get("SYSLOG_IDENTIFIER") == "facetd" and e.get("PRIORITY", "").isdigit() for e in entries) and entries)
need("PRIORITY 6 (info) on finish, 5 (notice) on abort",
     fin and fin[0]["PRIORITY"] == "6" and find(FACET_SAMPLE="JAB", FACET_STAGE="aborted", PRIORITY="5"))
need("no '<N>' prefix inside a MESSAGE", not [e for e in entries if e["MESSAGE"].startswith("<")])
if fin:
    print("     e.g. " + " ".join("%s=%s" % (k, fin[0][k]) for k in sorted(fin[0])))
sys.exit(not ok)
PY

# Without the journal: a file gets "<N>" prefixes, a terminal timestamps.
"$FACETD" --check-config -c "$T/j/facet.conf" >/dev/null
conf j bad.conf '\n[fit]\nmin_samples = -3\n'
"$FACETD" -c "$T/j/bad.conf" 2>"$T/plain.log"
check "stderr a file: sd-daemon '<3>' prefixes" grep -q '^<3>.*bad.conf:[0-9]*: ' "$T/plain.log"
$PY "$top/tests/pty_run.py" "$T/tty.log" "$FACETD" -c "$T/j/bad.conf"
check "stderr a terminal: timestamped lines, no '<N>'" \
	grep -qE '^[0-9]{4}-[0-9]{2}-[0-9]{2} [0-9]{2}:[0-9]{2}:[0-9]{2}\.[0-9]{3} error: .*bad.conf:[0-9]+: ' "$T/tty.log"
check "  and no line starts with '<'" [ -z "$(grep '^<' "$T/tty.log")" ]
finish
