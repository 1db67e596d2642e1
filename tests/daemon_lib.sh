# Shared by tests/t_daemon*.sh (sourced, not a test itself): finds the
# binaries, makes a temporary directory, starts/stops facetd, counts checks.
top=$(cd "$(dirname "$0")/.." && pwd)
B=${FACET_BUILD:-$top/build}
# FACET_CLI: another client build (the TSan tier runs its daemon with the
# plain client, whose start-up is not slowed down by instrumentation).
FACET=${FACET_CLI:-$B/facet}
FACETD=$B/facetd
PY=${PYTHON:-/usr/bin/python3}
H="$PY $top/tests/daemon_helper.py"
pass=0 fail=0

if [ ! -x "$FACETD" ] || [ ! -x "$FACET" ]; then
	echo "SKIP: $FACETD or $FACET not built"; exit 77
fi
if ! $PY -c 'import numpy' 2>/dev/null; then
	echo "SKIP: $PY has no numpy (python3-numpy) for the frame-set generator"; exit 77
fi
# ASan builds are slower; timing limits stay the same (they are the spec).
T=$(mktemp -d)
pids=()
cleanup() {
	for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null; done
	rm -rf "$T"
}
trap cleanup EXIT

ok() { pass=$((pass + 1)); echo "ok   $*"; }
bad() { fail=$((fail + 1)); echo "FAIL $*"; }
check() { local d=$1; shift; if "$@"; then ok "$d"; else bad "$d"; fi; }
jget() { $PY -c 'import json,sys; d=json.load(sys.stdin)
for k in sys.argv[1].split("."):
    d = d[int(k)] if isinstance(d, list) else d.get(k) if d is not None else None
print(json.dumps(d) if not isinstance(d, str) else d)' "$1"; }

# name W H SIGMA [EXPOSURE_US]: frame set + bench.inc in $T/name
gen() { mkdir -p "$T/$1" && $H gen "$T/$1" "$2" "$3" "$4" ${5:-}; }
# conf NAME FILE [extra ini text]: a daemon configuration for bench NAME
conf() {
	{ cat "$T/$1/bench.inc"
	  printf '[output]\ndirectory = %s\nsave_frames = true\n\n' "$T/$1/results"
	  printf '[daemon]\nsocket = %s\nlights_timeout_s = 60\n' "$T/$1/facetd.sock"
	  printf '%b' "${3:-}"; } >"$T/$1/$2"
}
# start NAME CONF: facetd in the background; waits for its socket
start() {
	local sock=$T/$1/facetd.sock
	"$FACETD" -c "$T/$1/$2" 2>>"$T/$1/facetd.log" &
	dpid=$!
	pids+=("$dpid")
	for _ in $(seq 100); do
		"$FACET" status --socket "$sock" >/dev/null 2>&1 && return 0
		sleep 0.05
	done
	echo "facetd did not come up; log:"; cat "$T/$1/facetd.log"
	return 1
}
wait_state() { # sock state [tries]
	for _ in $(seq "${3:-100}"); do
		[ "$("$FACET" status --json --socket "$1" 2>/dev/null | jget state)" = "$2" ] && return 0
		sleep 0.05
	done
	return 1
}
re() { [[ "$1" =~ $2 ]]; }
rc_and() { [ "$1" -eq "$2" ] || return 1; shift 2; "$@"; }   # exit status, then a command
stop() { kill -TERM "$1" 2>/dev/null; wait "$1" 2>/dev/null; }


# Sanitizer reports in any daemon log are failures; then the summary line.
finish() {
	local hits
	local pat='ERROR: (AddressSanitizer|LeakSanitizer)|runtime error:|WARNING: ThreadSanitizer'
	hits=$(cat "$T"/*/facetd.log 2>/dev/null | grep -cE "$pat")
	[ "$hits" -eq 0 ] || cat "$T"/*/facetd.log | grep -A40 -m1 -E "$pat"
	check "no sanitizer reports in the daemon logs ($hits)" [ "$hits" -eq 0 ]
	echo "$pass passed, $fail failed"
	[ $fail -eq 0 ]
}

# A free TCP port on 127.0.0.1 (the kernel's choice; released at once).
free_port() { $PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
# http_conf NAME FILE PORT [extra [http] lines]: conf with an [http] group serving the page.
http_conf() {
	conf "$1" "$2" "$(printf '\n[http]\nlisten = 127.0.0.1:%s\nweb_dir = %s/web\n%b' "$3" "$top" "${4:-}")\n"
}
