#!/bin/bash
# Durability of a result (SPEC §6), seen in the system calls of `facet fit`
# under strace: every file of the result and the result directory itself are
# fsync'd under the temporary name before the one rename into place, and the
# parent directory is fsync'd after it. Prints "N passed, N failed" last.
set -u
B=${FACET_BUILD:-build}
T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
if ! command -v strace >/dev/null; then
	echo "SKIP: strace not installed"
	exit 77
fi
python3 scripts/gen-dome-conf.py 8 32 24 300 fit.min_samples=4 >"$T/b.conf"
"$B/facet" render -c "$T/b.conf" -o "$T/set" --sigma-deg 6 --kd 400000 --ks 8000000 >/dev/null || exit 1
mkdir "$T/res"
# LeakSanitizer cannot run under ptrace: no leak check in the traced run.
ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}detect_leaks=0" strace -f -y -qq -e trace=fsync,fdatasync,rename,renameat,renameat2 -o "$T/trace" \
	"$B/facet" fit -c "$T/b.conf" -i "$T/set" -o "$T/res/out" --quiet 2>/dev/null || { echo "FAIL fit"; exit 1; }
python3 - "$T/trace" "$(cd "$T/res" && pwd -P)" <<'PY'
import os, re, sys
trace, parent = sys.argv[1], sys.argv[2]
final = os.path.join(parent, "out")
lines = open(trace).read().splitlines()
renames = [i for i, l in enumerate(lines) if re.search(r"rename\w*\(.*%s\"" % re.escape(final), l)
           or re.search(r"rename\w*\(.*\"out\"", l)]
ok = fail = 0
def check(name, cond):
    global ok, fail
    print(("ok   " if cond else "FAIL ") + name)
    ok, fail = ok + bool(cond), fail + (not cond)
check("one rename of the result into place (%d)" % len(renames), len(renames) == 1)
if renames:
    r = renames[0]
    m = re.search(r'"([^"]*\.out\.tmp-fit-[^"/]*)"', lines[r])
    tmp = m.group(1) if m else ""
    if tmp and not tmp.startswith("/"):
        tmp = os.path.join(parent, os.path.basename(tmp))
    synced = set()
    for l in lines[:r]:
        m = re.search(r"f(?:data)?sync\(\d+<([^>]*)>\) = 0", l)
        if m:
            synced.add(m.group(1))
    names = sorted(os.listdir(final))
    check("the result has its files (%s)" % " ".join(names),
          {"report.json", "facet.conf", "preview.png", "sigma_alpha.tiff"} <= set(names))
    for n in names:
        check("%s fsync'd before the rename" % n, os.path.join(tmp, n) in synced)
    check("the result directory fsync'd before the rename", tmp in synced)
    after = [l for l in lines[r + 1:] if re.search(r"fsync\(\d+<%s>\) = 0" % re.escape(parent), l)]
    check("the parent directory fsync'd after the rename", len(after) >= 1)
print("%d passed, %d failed" % (ok, fail))
sys.exit(1 if fail else 0)
PY
