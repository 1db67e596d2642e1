#!/bin/bash
# facetd under valgrind: start, measurements, status, lights,
# hostile input, reload, SIGTERM during a measurement; memcheck must report
# no errors and no definite or indirect leaks.
set -u
. "$(dirname "$0")/daemon_lib.sh"

if ! command -v valgrind >/dev/null; then
	echo "SKIP: valgrind not installed"; exit 77
fi
if grep -q __asan_init "$FACETD" 2>/dev/null; then
	echo "SKIP: $FACETD is an ASan build (valgrind runs on the plain build)"; exit 77
fi
gen tiny 32 24 6 100 || { echo "generator failed"; exit 1; }
conf tiny vg.conf '\n'
sed -i 's/^min_samples = 4/min_samples = 4\nthreads = 2/' "$T/tiny/vg.conf"
S=$T/tiny/facetd.sock
valgrind -q --error-exitcode=42 --leak-check=full --errors-for-leak-kinds=definite,indirect \
	--show-leak-kinds=definite,indirect --log-file="$T/vg.log" \
	"$FACETD" -c "$T/tiny/vg.conf" 2>>"$T/tiny/facetd.log" &
vpid=$!
pids+=("$vpid")
for _ in $(seq 200); do "$FACET" status --socket "$S" >/dev/null 2>&1 && break; sleep 0.1; done
wait_state "$S" idle 200
for i in 1 2 3; do "$FACET" measure --sample V$i --socket "$S" >/dev/null || bad "measure V$i"; done
"$FACET" status --socket "$S" >/dev/null
"$FACET" lights L1 --socket "$S" >/dev/null
"$FACET" lights off --socket "$S" >/dev/null
ab=$($H abuse "$S")
check "under valgrind: hostile clients answered" [ "$(echo "$ab" | jget garbage.ok)" = false ]
$H req "$S" '{"cmd":"reload"}' >/dev/null
wait_state "$S" idle 200
"$FACET" measure --no-wait --sample VT --socket "$S" >/dev/null
sleep 0.2
kill -TERM $vpid
wait $vpid; rc=$?
check "under valgrind: exit status $rc (42 = memcheck errors)" [ $rc -eq 0 ]
check "under valgrind: memcheck log empty" [ ! -s "$T/vg.log" ]
[ -s "$T/vg.log" ] && head -n 60 "$T/vg.log"
check "under valgrind: measurements succeeded" [ "$(grep -c 'done:' "$T/tiny/facetd.log")" -ge 3 ]
finish
