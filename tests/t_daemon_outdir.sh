#!/bin/bash
# One output directory, several writers: facetd locks [output] directory,
# so a second facetd on it (own socket) refuses to start with a message
# naming the first one's pid, and leaves no socket behind; a `facet fit`
# writing into the same directory while facetd starts (and cleans up stale
# temporaries) is never disturbed; facetd removes only its own temporaries
# whose owner is gone. Prints "N passed, N failed" last.
set -u
. "$(dirname "$0")/daemon_lib.sh"

D=$T/results
mkdir -p "$D"
# A fit that takes a few seconds: 640x480, 16 lights, normals fitted, 1 thread.
python3 "$top/scripts/gen-dome-conf.py" 16 640 480 600 fit.min_samples=4 fit.fit_normals=true \
	fit.threads=1 >"$T/render.conf"
"$FACET" render -c "$T/render.conf" -o "$T/frames" --sigma-deg 6 >/dev/null || { echo "render failed"; exit 1; }
daemon_conf() { # NAME: facetd configuration replaying the frame set into $D
	mkdir -p "$T/$1"
	{ python3 "$top/scripts/gen-dome-conf.py" 16 640 480 600 fit.min_samples=4 \
		camera.device="$T/frames" output.directory="$D"
	  printf '\n[daemon]\nsocket = %s\n' "$T/$1/facetd.sock"; } >"$T/$1/facet.conf"
}
daemon_conf a
daemon_conf b

# Stale temporaries: facetd's own (owner gone) and one of a killed `facet fit`.
mkdir -p "$D/.20250101T000000Z-X.tmp-facetd-Ab3dEf/frames" "$D/.old.tmp-fit-Ab3dEf"

"$FACET" fit -i "$T/frames" -o "$D/fitres" --quiet >"$T/fit.out" 2>&1 &
fit_pid=$!
for _ in $(seq 200); do
	ls -d "$D"/.fitres.tmp-fit-* >/dev/null 2>&1 && break
	sleep 0.02
done
start a facet.conf || exit 1
a_pid=$dpid
fit_tmp=$(ls -d "$D"/.fitres.tmp-fit-* 2>/dev/null)
running=0; kill -0 $fit_pid 2>/dev/null && running=1
check "facet fit still in flight when facetd started (temporary $(basename "${fit_tmp:-none}"))" \
	[ -n "$fit_tmp" -a "$running" -eq 1 ]
check "facetd removed its stale temporary" [ ! -e "$D/.20250101T000000Z-X.tmp-facetd-Ab3dEf" ]
check "  but not facet fit's temporary (stale or in flight)" [ -d "$D/.old.tmp-fit-Ab3dEf" ]
# (the archive, facet.db with its WAL files, is the only file facetd adds)
check "the lock leaves no file in the directory" \
	[ -z "$(ls -A "$D" | grep -v -e fitres -e '^\.old\.tmp-fit-' -e '^facet\.db\(-wal\|-shm\)\?$')" ]

"$FACETD" -c "$T/b/facet.conf" 2>"$T/b/facetd.log"; rc=$?
msg=$(grep -m1 'in use by another facetd' "$T/b/facetd.log")
check "second facetd on the same output directory refused (rc $rc): ${msg:-$(cat "$T/b/facetd.log")}" \
	rc_and "$rc" 1 grep -q "\[output\] directory $D is in use by another facetd (pid $a_pid holds its lock)" "$T/b/facetd.log"
check "  and left no socket behind" [ ! -e "$T/b/facetd.sock" ]
check "  first one still serving" "$FACET" status --socket "$T/a/facetd.sock" >/dev/null

wait $fit_pid; rc=$?
check "concurrent facet fit succeeded (rc $rc)" [ "$rc" -eq 0 ]
check "  its result is complete" [ -s "$D/fitres/report.json" -a -s "$D/fitres/sigma_alpha.tiff" ]
check "  no temporary of it left" [ -z "$(ls -d "$D"/.fitres.tmp-* 2>/dev/null)" ]

stop $a_pid
start b facet.conf || exit 1
check "after the first stops, the second starts" "$FACET" status --socket "$T/b/facetd.sock" >/dev/null
stop $dpid
finish
