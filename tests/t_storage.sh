#!/bin/bash
# facetd with its results directory on a full, then read-only, filesystem
# (a small tmpfs): the measurement fails with a message naming the path and
# the free space, the daemon stays idle (not "fault", the camera is not
# reopened), and the next measurement on a freed disk succeeds. Needs root
# to mount the tmpfs; skips (77) otherwise.
set -u
. "$(dirname "$0")/daemon_lib.sh"

M=$T/results-fs
mkdir -p "$M"
if [ "$(id -u)" != 0 ] || ! mount -t tmpfs -o size=4m facet-full "$M" 2>/dev/null; then
	echo "SKIP: cannot mount a tmpfs (needs root)"; exit 77
fi
trap 'umount -l "$M" 2>/dev/null; cleanup' EXIT

gen small 64 48 6 || { echo "generator failed"; exit 1; }
S=$T/small/facetd.sock
conf small facet.conf '\n'
# The archive lives off the small filesystem: a database open for writing
# would keep the kernel from remounting it read-only below.
sed -i "s#^directory = .*#directory = $M/results\ndatabase = $T/facet.db#" "$T/small/facet.conf"
start small facet.conf || exit 1
pid=$dpid
wait_state "$S" idle
drivers=$("$FACET" status --json --socket "$S" | jget drivers)

# Disk full: fill what is left.
mkdir -p "$M/results"
dd if=/dev/zero of="$M/filler" bs=64k >/dev/null 2>&1
"$FACET" measure --sample FULL --socket "$S" >"$T/full.txt" 2>&1
rc=$?
echo "     $(head -c 400 "$T/full.txt")"
check "disk full: measurement fails (rc $rc)" [ "$rc" -ne 0 ]
check "  the message names the results path" grep -q "$M/results" "$T/full.txt"
check "  and the free space" grep -q "MiB free" "$T/full.txt"
st=$("$FACET" status --json --socket "$S")
check "  status stays idle, not fault ($(echo "$st" | jget state))" [ "$(echo "$st" | jget state)" = idle ]
check "  no fault reason" [ "$(echo "$st" | jget fault)" = null ]
check "  the camera was not reopened" [ "$(echo "$st" | jget drivers)" = "$drivers" ]
check "  no temporary left behind" [ -z "$(ls -A "$M/results")" ]

rm -f "$M/filler"
"$FACET" measure --sample FREED --socket "$S" >"$T/freed.txt" 2>&1
rc=$?
check "freed disk: the next measurement succeeds (rc $rc)" [ "$rc" -eq 0 ]
check "  one result directory" [ "$(ls "$M/results" | wc -l)" -eq 1 ]

# Read-only results filesystem.
mount -o remount,ro "$M"
"$FACET" measure --sample RO --socket "$S" >"$T/ro.txt" 2>&1
rc=$?
mount -o remount,rw "$M"
echo "     $(head -c 400 "$T/ro.txt")"
check "read-only: measurement fails (rc $rc)" [ "$rc" -ne 0 ]
check "  the message names the results path" grep -q "$M/results" "$T/ro.txt"
check "  status stays idle" [ "$("$FACET" status --json --socket "$S" | jget state)" = idle ]
"$FACET" measure --sample AGAIN --socket "$S" >/dev/null 2>&1
check "writable again: measurement succeeds" [ $? -eq 0 ]
check "rig opened once, no camera fault logged" \
	[ "$(grep -c 'rig open' "$T/small/facetd.log")" -eq 1 -a "$(grep -c 'camera fault' "$T/small/facetd.log")" -eq 0 ]
stop "$pid"
finish
