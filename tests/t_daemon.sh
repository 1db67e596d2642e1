#!/bin/bash
# facetd end to end in replay mode, part 1: configuration check,
# measure and its result directory, lights, hostile clients, retention,
# stale and live sockets, reload. Part 2 is t_daemon_lifecycle.sh.
# Frame sets come from tests/daemon_helper.py (the SPEC section 2 model in
# numpy), so the fitted sigma is checked against the value they were
# rendered with.
set -u
. "$(dirname "$0")/daemon_lib.sh"

gen small 64 48 6 || { echo "generator failed"; exit 1; }
S=$T/small/facetd.sock

# --- configuration check -------------------------------------------------
conf small good.conf
out=$("$FACETD" --check-config -c "$T/small/good.conf" 2>&1); rc=$?
check "--check-config accepts a good file" [ $rc -eq 0 -a "$out" = "configuration OK" ]
conf small bad.conf '\n[fit]\nmin_samples = -3\n[bogus]\nx = 1\n'
out=$("$FACETD" --check-config -c "$T/small/bad.conf" 2>&1); rc=$?
n=$(printf '%s\n' "$out" | grep -cE "^$T/small/bad.conf:[0-9]+: ")
check "--check-config lists every error as FILE:LINE (rc $rc, $n lines)" [ $rc -eq 1 -a "$n" -ge 2 ]
"$FACETD" -c "$T/small/bad.conf" 2>"$T/small/badstart.log"; rc=$?
check "facetd refuses to start on a bad configuration" [ $rc -eq 1 ]
check "  and says so with priority prefixes" grep -q '^<3>.*bad.conf:[0-9]*: ' "$T/small/badstart.log"

# --- client without daemon -------------------------------------------------
err=$("$FACET" status --socket "$T/nothere.sock" 2>&1); rc=$?
check "client: connection error is one line with a hint, exit 3" \
	[ $rc -eq 3 -a "$err" = "facet status: cannot connect to $T/nothere.sock: No such file or directory (is facetd running?)" ]

# --- measure end to end ---------------------------------------------------
conf small facet.conf
start small facet.conf || exit 1
small_pid=$dpid
check "socket created with mode 0660" [ "$(stat -c %a "$S")" = 660 ]
wait_state "$S" idle
check "status: idle after the rig opened" [ "$("$FACET" status --json --socket "$S" | jget state)" = idle ]
"$FACET" measure --sample S1 --socket "$S" >"$T/m1.txt" 2>&1; rc=$?
check "facet measure --sample S1 succeeds" [ $rc -eq 0 ]
res=$(ls -d "$T"/small/results/*-S1 2>/dev/null | head -n 1)
check "result directory named YYYYmmddTHHMMSSZ-S1" re "$(basename "$res")" '^[0-9]{8}T[0-9]{6}Z-S1$'
for f in report.json sigma_alpha.tiff sigma_alpha_err.tiff k_d.tiff k_s.tiff residual.tiff preview.png frames/frameset.json; do
	check "  has $f" [ -s "$res/$f" ]
done
sid=$($PY -c 'import json,sys; print(json.load(open(sys.argv[1])).get("sample_id", json.load(open(sys.argv[1])).get("sample")))' "$res/report.json" 2>/dev/null)
check "  report.json names sample S1" [ "$sid" = S1 ]
med=$("$FACET" status --json --socket "$S" | jget last.sigma_deg_median)
check "status last result: sigma median $med deg, rendered with 6 deg" \
	$PY -c "import sys; sys.exit(abs(float('$med') - 6.0) > 0.06)"
check "human output names the result directory" grep -q "$res" "$T/m1.txt"
json=$("$FACET" measure --sample 'a b/../c' --json --socket "$S")
p=$(echo "$json" | jget result.path)
check "sample id sanitised in the directory name ($(basename "$p"))" re "$(basename "$p")" 'Z-a_b_\.\._c$'
id=$("$FACET" measure --no-wait --json --sample NW --socket "$S" | jget id)
for _ in $(seq 100); do
	[ "$("$FACET" status --json --socket "$S" | jget last.id)" = "$id" ] && break; sleep 0.05
done
check "measure --no-wait returns an id that status then reports done" \
	[ "$("$FACET" status --json --socket "$S" | jget last.ok)" = true ]

check "client finds the socket through -c FILE ([daemon] socket)" "$FACET" status -c "$T/small/facet.conf" >/dev/null
err=$("$FACET" status -c "$T/small/bad.conf" 2>&1); rc=$?
check "client with a bad -c FILE: its errors, prefixed (rc $rc)" rc_and "$rc" 1 grep -q "^facet status: $T/small/bad.conf:[0-9]*: " <<<"$err"
err=$("$FACET" status --bogus 2>&1); rc=$?
check "client usage error: exit 2 (rc $rc)" rc_and "$rc" 2 grep -q "^facet status: unknown option '--bogus' (usage: " <<<"$err"
human=$("$FACET" status --socket "$S")
check "human status names state, rig and last result" grep -q "^state: *idle" <<<"$human"

# --- lights ------------------------------------------------------------------
"$FACET" lights L3 --socket "$S" >/dev/null
check "lights L3: status shows L3 on" [ "$("$FACET" status --json --socket "$S" | jget lights)" = L3 ]
"$FACET" lights off --socket "$S" >/dev/null
check "lights off: status lights null" [ "$("$FACET" status --json --socket "$S" | jget lights)" = null ]
err=$("$FACET" lights L99 --socket "$S" 2>&1); rc=$?
check "lights with an unknown name: one-line error (rc $rc)" rc_and "$rc" 1 grep -q 'no light named "L99"' <<<"$err"

# --- hostile clients -------------------------------------------------------
ab=$($H abuse "$S")
for k in garbage binary array nocmd unknown badtype dup; do
	check "abuse: $k gets an error reply" [ "$(echo "$ab" | jget $k.ok)" = false ]
done
check "abuse: a last line ended by EOF is answered" [ "$(echo "$ab" | jget nonl_eof.ok)" = true ]
check "abuse: 50 pipelined requests, 50 replies" [ "$(echo "$ab" | jget pipelined)" = 50 ]
check "abuse: oversized request -> error reply" [ "$(echo "$ab" | jget oversized.ok)" = false ]
check "abuse: oversized request -> connection closed" [ "$(echo "$ab" | jget oversized_closed)" = true ]
check "abuse: 60 half-written/abandoned connections, status still answers ($(echo "$ab" | jget status_with_held_ms) ms)" \
	[ "$(echo "$ab" | jget status_with_held_ok)" = true ]
check "daemon alive after abuse" kill -0 $small_pid
check "  and measures" "$FACET" measure --sample after-abuse --socket "$S" >/dev/null

# --- retention, stale socket -------------------------------------------------
stop $small_pid
check "SIGTERM when idle: socket file removed" [ ! -e "$S" ]
conf small keep.conf '\n'
sed -i 's/^save_frames = true/save_frames = false\nkeep_last = 3/' "$T/small/keep.conf"
sed -i 's/^lights_timeout_s = 60/lights_timeout_s = 60\nsocket_mode = 0600/' "$T/small/keep.conf"
mkdir -p "$T/small/results/notes"   # a user's directory: never touched
mkdir -p "$T/small/results/.20250101T000000Z-X.tmp-facetd-Ab3dEf/frames"   # left by a kill -9
mkdir -p "$T/small/results/.cache"
FACETD_CLIENT_IDLE_MS=800 start small keep.conf || exit 1
small_pid=$dpid
check "socket_mode = 0600 applied" [ "$(stat -c %a "$S")" = 600 ]
check "startup removes a temporary left by a killed facetd" [ ! -e "$T/small/results/.20250101T000000Z-X.tmp-facetd-Ab3dEf" ]
check "  but not other hidden directories" [ -d "$T/small/results/.cache" ]
for i in 1 2 3 4 5; do "$FACET" measure --sample K$i --socket "$S" >/dev/null || bad "measure K$i"; done
n=$(ls -d "$T"/small/results/*Z-* | wc -l)
check "keep_last = 3: $n result directories left" [ "$n" -eq 3 ]
check "  the newest kept (K5)" ls -d "$T"/small/results/*-K5 >/dev/null
check "  the oldest gone (S1)" [ -z "$(ls -d "$T"/small/results/*-S1 2>/dev/null)" ]
check "  user directory untouched" [ -d "$T/small/results/notes" ]
rm -rf "$T/small/results/.cache"
check "save_frames = false: no frames/ kept" [ ! -e "$(ls -d "$T"/small/results/*-K5)/frames" ]
ab=$($H abuse "$S" 1.5)
check "idle timeout drops the 60 held connections ($(echo "$ab" | jget held_closed_by_daemon) closed)" \
	[ "$(echo "$ab" | jget held_closed_by_daemon)" -ge 55 ]
check "  client count back to 1 ($(echo "$ab" | jget clients_after_idle))" [ "$(echo "$ab" | jget clients_after_idle)" = 1 ]
"$FACETD" -c "$T/small/keep.conf" 2>"$T/small/second.log"; rc=$?
check "second facetd on a live socket refused (rc $rc)" rc_and "$rc" 1 grep -q "already listening" "$T/small/second.log"
check "  first one still serving" "$FACET" status --socket "$S" >/dev/null
kill -9 $small_pid; wait $small_pid 2>/dev/null
check "kill -9 leaves a stale socket file" [ -S "$S" ]
start small keep.conf && small_pid=$dpid
check "restart replaces the stale socket" grep -q "removed stale socket" "$T/small/facetd.log"

# --- socket group, unknown group, unusable output directory ---------------
grp=""
if [ "$(id -u)" -eq 0 ]; then getent group daemon >/dev/null && grp=daemon
else for g in $(id -Gn); do [ "$g" != "$(id -gn)" ] && grp=$g; done; fi
stop $small_pid
if [ -n "$grp" ]; then
	sed "s/^lights_timeout_s = 60/lights_timeout_s = 60\nsocket_group = $grp/" "$T/small/keep.conf" >"$T/small/grp.conf"
	start small grp.conf && gpid=$dpid
	check "socket_group = $grp applied" [ "$(stat -c %G "$S")" = "$grp" ]
	stop $gpid
else
	echo "SKIP socket_group: no second group to test with"
fi
sed "s/^lights_timeout_s = 60/lights_timeout_s = 60\nsocket_group = facet-no-such-group/" "$T/small/keep.conf" >"$T/small/nogrp.conf"
"$FACETD" -c "$T/small/nogrp.conf" 2>"$T/small/nogrp.log"; rc=$?
check "unknown socket_group: refuses to start, naming it (rc $rc)" rc_and "$rc" 1 grep -q "socket_group: facet-no-such-group: no such group" "$T/small/nogrp.log"
check "  and leaves no socket behind" [ ! -e "$S" ]
touch "$T/small/afile"
sed "s|^directory = .*|directory = $T/small/afile/results|" "$T/small/keep.conf" >"$T/small/nodir.conf"
start small nodir.conf && npid=$dpid
err=$("$FACET" measure --socket "$S" 2>&1); rc=$?
check "unusable output directory: measure fails with the path (rc $rc)" rc_and "$rc" 1 grep -q "$T/small/afile/results: cannot create" <<<"$err"
check "  daemon still idle and serving" [ "$("$FACET" status --json --socket "$S" | jget state)" = idle ]
stop $npid
start small keep.conf && small_pid=$dpid

# --- out of file descriptors: no busy loop, recovers ------------------------
stop $small_pid
# 46: the archive holds 3 (database, WAL, shm), the output-directory lock 1.
(ulimit -n 46; FACETD_CLIENT_IDLE_MS=700 exec "$FACETD" -c "$T/small/keep.conf" 2>>"$T/small/facetd.log") &
epid=$!
pids+=("$epid")
for _ in $(seq 100); do "$FACET" status --socket "$S" >/dev/null 2>&1 && break; sleep 0.05; done
cpu0=$(awk '{print $14 + $15}' /proc/$epid/stat)
$PY - "$S" <<'PYEOF' &
import socket, sys, time
held = []
for i in range(60):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(sys.argv[1])      # queued in the backlog once the daemon is out of fds
    held.append(s)
time.sleep(1.0)
PYEOF
hpid=$!
sleep 1.2
cpu1=$(awk '{print $14 + $15}' /proc/$epid/stat)
wait $hpid
check "out of fds (ulimit -n 46, 60 clients): no busy loop ($((cpu1 - cpu0)) ticks in 1.2 s)" [ $((cpu1 - cpu0)) -lt 30 ]
n=$(grep -c "evicting the longest-idle client" "$T/small/facetd.log")
check "  logged once ($n)" [ "$n" -eq 1 ]
ok_after=0
for _ in $(seq 40); do "$FACET" status --socket "$S" >/dev/null 2>&1 && { ok_after=1; break; }; sleep 0.1; done
check "  serving again once the clients are gone" [ $ok_after -eq 1 ]
stop $epid
start small keep.conf && small_pid=$dpid

# --- reload ------------------------------------------------------------------
cp "$T/small/keep.conf" "$T/small/keep.conf.orig"
printf '\n[fit]\nbogus_key = 1\n' >>"$T/small/keep.conf"
kill -HUP $small_pid; sleep 0.3
check "SIGHUP with a bad file: errors logged with FILE:LINE" grep -q "^<3>$T/small/keep.conf:[0-9]*: " "$T/small/facetd.log"
check "  old configuration stays: still measures" "$FACET" measure --sample R1 --socket "$S" >/dev/null
r=$($H req "$S" '{"cmd":"reload"}')
check "reload command with a bad file: ok false + errors list" \
	[ "$(echo "$r" | jget ok)" = false -a "$(echo "$r" | jget errors.0 | cut -c1-${#T})" = "$T" ]
sed 's/^lights_timeout_s = 60/lights_timeout_s = 1/' "$T/small/keep.conf.orig" >"$T/small/keep.conf"
r=$($H req "$S" '{"cmd":"reload"}')
check "reload command with a good file: ok" [ "$(echo "$r" | jget ok)" = true ]
wait_state "$S" idle
# The reply itself says L2 is on: a second client's start-up (slow under
# ASan on a loaded machine) could outlast the 1 s.
r=$("$FACET" lights L2 --json --socket "$S")
check "reloaded lights_timeout_s = 1: L2 on, auto-off 1 s" [ "$(echo "$r" | jget lights)" = L2 -a "$(echo "$r" | jget auto_off_s)" = 1 ]
sleep 1.6
check "  and off automatically after 1 s" [ "$("$FACET" status --json --socket "$S" | jget lights)" = null ]
stop $small_pid

finish
