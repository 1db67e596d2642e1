#!/bin/bash
# Runs every test program of one or more build trees and prints one
# summary line last: "N passed, N failed, N skipped".
#   build/tests/test_*   cmocka programs (their "[  PASSED  ] n test(s)" lines are counted)
#   tests/t_*.sh         shell tests; they may print "N passed, N failed" last,
#                        else exit 0 = 1 passed, 77 = 1 skipped, other = 1 failed
# FACET_TEST_WRAPPER, when set, runs each test program (e.g. under qemu);
# FACET_TEST_TIMEOUT (s, default 600) bounds each program.
# FACET_BUILD is set to the build tree for each run. Set TESTS="pattern ..."
# to run only the tests whose name contains one of the patterns.
set -u
top=$(cd "$(dirname "$0")/.." && pwd)
pass=0 fail=0 skip=0
failed_names=()
log_dir=$(mktemp -d)
trap 'rm -rf "$log_dir"' EXIT

count() { # name rc logfile
	local name=$1 rc=$2 log=$3 p f s line
	p=$(grep -aE '^\[  PASSED  \] [0-9]+ test' "$log" | awk '{s+=$4} END {print s+0}')
	f=$(grep -aE '^\[  FAILED  \] [0-9]+ test' "$log" | awk '{s+=$4} END {print s+0}')
	s=$(grep -aE '^\[  SKIPPED \] [0-9]+ test' "$log" | awk '{s+=$4} END {print s+0}')
	if [ $((p + f + s)) -eq 0 ]; then
		line=$(grep -aE '^([A-Za-z]+: )?[0-9]+ passed, [0-9]+ failed' "$log" | tail -n 1)
		if [ -n "$line" ]; then
			p=$(echo "$line" | sed -E 's/^([A-Za-z]+: )?([0-9]+) passed.*/\2/')
			f=$(echo "$line" | sed -E 's/.* ([0-9]+) failed.*/\1/')
			s=$(echo "$line" | grep -oE '[0-9]+ skipped' | grep -oE '[0-9]+' || echo 0)
		elif [ "$rc" -eq 0 ]; then p=1
		elif [ "$rc" -eq 77 ]; then s=1
		else f=1
		fi
	fi
	# A crash or a non-zero exit is a failure even when the counts said pass.
	if [ "$rc" -ne 0 ] && [ "$rc" -ne 77 ] && [ "$f" -eq 0 ]; then f=1; fi
	pass=$((pass + p)); fail=$((fail + f)); skip=$((skip + s))
	if [ "$f" -gt 0 ]; then
		failed_names+=("$name")
		echo "---- $name FAILED (exit $rc); output:"
		tail -n 60 "$log"
	elif [ "$rc" -eq 77 ] || [ "$s" -gt 0 ]; then
		echo "SKIP $name: $(grep -aiE 'skip' "$log" | tail -n 1)"
	else
		echo "ok   $name ($p)"
	fi
}

selected() { # name: in TESTS (space-separated patterns), or TESTS unset
	local p
	[ -z "${TESTS:-}" ] && return 0
	for p in $TESTS; do [[ "$1" == *"$p"* ]] && return 0; done
	return 1
}

for build in "$@"; do
	export FACET_BUILD="$top/$build"
	export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=0}
	export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
	echo "== tests in $build"
	for t in "$top/$build"/tests/test_*; do
		[ -x "$t" ] || continue
		case "$t" in *.o|*.d) continue ;; esac
		name="$build/$(basename "$t")"
		selected "$name" || continue
		log="$log_dir/log"
		(cd "$top" && timeout "${FACET_TEST_TIMEOUT:-600}" ${FACET_TEST_WRAPPER:-} "$t") >"$log" 2>&1
		count "$name" $? "$log"
	done
	for t in "$top"/tests/t_*.sh; do
		[ -f "$t" ] || continue
		name="$build/$(basename "$t")"
		selected "$name" || continue
		log="$log_dir/log"
		(cd "$top" && timeout 600 bash "$t") >"$log" 2>&1
		count "$name" $? "$log"
	done
done
if [ ${#failed_names[@]} -gt 0 ]; then
	echo "failed: ${failed_names[*]}"
fi
echo "$pass passed, $fail failed, $skip skipped"
[ "$fail" -eq 0 ]
