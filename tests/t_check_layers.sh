#!/bin/bash
# scripts/check-layers.sh: passes on the repository, and on a small tree
# fails on an include that points up (naming file, line and header), on a
# peer include (cli <-> daemon), on an allow-list entry that is no longer
# needed; passes when the upward include is allow-listed or points down.
# Prints "N passed, N failed" last.
set -u
top=$(cd "$(dirname "$0")/.." && pwd)
chk=$top/scripts/check-layers.sh
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
pass=0 fail=0

# expect NAME WANT_RC PATTERN ROOT [ALLOW]: run the check, compare.
expect() {
	local name=$1 want=$2 pattern=$3 rc
	shift 3
	"$chk" "$@" >"$T/out" 2>&1
	rc=$?
	if [ "$rc" -eq "$want" ] && grep -qE -- "$pattern" "$T/out"; then
		pass=$((pass + 1)); echo "ok   $name: $(head -n 1 "$T/out")"
	else
		fail=$((fail + 1)); echo "FAIL $name: exit $rc (want $want), /$pattern/ in:"
		sed 's/^/     /' "$T/out"
	fi
}

expect repository 0 '^check-layers: ok' "$top"

R=$T/tree
mkdir -p "$R"/{common,model,io,config,core,cli,daemon,tests}
printf '#include <stdio.h>\n#include "common/err.h"\n' >"$R/model/a.h"
printf '#include "model/a.h"\n#include "config/c.h"\n#include "local.h"\n' >"$R/io/b.c"
printf '#include "core/x.h"\n' >"$R/tests/test_any.c"      # tests are on top
: >"$R/scripts-allow.txt"
expect clean-tree 0 'ok \(0 allow-listed' "$R" "$R/scripts-allow.txt"

printf '/* x */\n  #  include "io/b.h"\n' >>"$R/model/a.h"
expect upward-include 1 '^model/a.h:4: includes io/b.h: layer io is not below model' \
	"$R" "$R/scripts-allow.txt"

printf '# model may use io for now\nmodel/a.h io/b.h\n' >"$R/scripts-allow.txt"
expect allow-listed 0 'ok \(1 allow-listed' "$R" "$R/scripts-allow.txt"

printf '#include "daemon/d.h"\n' >"$R/cli/main.c"
expect peer-include 1 '^cli/main.c:1: includes daemon/d.h: layer daemon is not below cli' \
	"$R" "$R/scripts-allow.txt"
rm "$R/cli/main.c"

sed -i '$d' "$R/model/a.h"
expect stale-entry 1 "'model/a.h io/b.h' no longer includes upward" "$R" "$R/scripts-allow.txt"

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
