#!/bin/bash
# Runs each libFuzzer harness of BUILD_DIR for SECONDS (make fuzz):
#   scripts/fuzz.sh BUILD_DIR SECONDS TARGET...
# Corpus: tests/fuzz/seeds/TARGET (committed) plus BUILD_DIR/corpus/TARGET
# (what the runs found, kept between runs); dictionary tests/fuzz/TARGET.dict
# when there is one. A crash is written to tests/fuzz/regress/TARGET/ (commit
# it: test_fuzz_regress replays it in every make check). Prints per target
# the executions and edges covered, then "N passed, N failed" last.
set -u
b=$1 secs=$2
shift 2
top=$(cd "$(dirname "$0")/.." && pwd)
pass=0 fail=0
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:allocator_may_return_null=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
for t in "$@"; do
	corpus=$b/corpus/$t
	regress=$top/tests/fuzz/regress/$t
	mkdir -p "$corpus" "$regress"
	dict=()
	[ -f "$top/tests/fuzz/$t.dict" ] && dict=(-dict="$top/tests/fuzz/$t.dict")
	log=$b/fuzz-$t.log
	"$b/fuzz_$t" -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -max_len=65536 \
		-print_final_stats=1 -artifact_prefix="$regress/" "${dict[@]}" \
		"$corpus" "$top/tests/fuzz/seeds/$t" >"$log" 2>&1
	rc=$?
	execs=$(grep -oE 'stat::number_of_executed_units: *[0-9]+' "$log" | grep -oE '[0-9]+$')
	cov=$(grep -oE '^#[0-9]+[[:space:]]+(DONE|pulse|NEW|REDUCE|INITED)[[:space:]]+cov: [0-9]+' "$log" |
		tail -n 1 | grep -oE '[0-9]+$')
	if [ "$rc" -eq 0 ]; then
		pass=$((pass + 1))
		echo "fuzz $t: ${execs:-?} executions, ${cov:-?} edges covered, no crash (${secs} s)"
	else
		fail=$((fail + 1))
		echo "FAIL fuzz $t (exit $rc): ${execs:-?} executions; input saved in $regress:"
		grep -E 'ERROR|SUMMARY|artifact' "$log" | head -n 8
	fi
done
echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
