#!/bin/bash
# The LED state, told truthfully by facetd. The sim light driver's injected
# faults stand for a gpiochip that can no longer be read and for a line
# that does not switch off: an unreadable state is "unknown" in status,
# never "off"; a failed all-off fails the measurement, puts facetd in
# "fault" naming the lights, and the re-open (which switches every LED off
# again) brings it back to idle.
set -u
. "$(dirname "$0")/daemon_lib.sh"

gen small 64 48 6 || { echo "generator failed"; exit 1; }
S=$T/small/facetd.sock
conf small facet.conf '\n'

# --- a state that cannot be read ---------------------------------------------
FACET_SIM_LIGHTS_FAULT=unreadable start small facet.conf || exit 1
pid=$dpid
wait_state "$S" idle
lights=$("$FACET" status --json --socket "$S" | jget lights)
check "unreadable LED state: status says unknown, not off ($lights)" [ "$lights" = unknown ]
"$FACET" status --socket "$S" >"$T/status.txt" 2>&1
check "  and so does the plain status" grep -qi 'unknown' "$T/status.txt"
stop $pid
check "  at shutdown facetd says it cannot confirm the LEDs off" \
	grep -q 'LED state could not be read back' "$T/small/facetd.log"

# --- an all-off that fails ---------------------------------------------------
# The 1st all-off is the rig's at open; the 2nd starts the measurement.
FACET_SIM_LIGHTS_FAULT=off-fails=2 start small facet.conf || exit 1
pid=$dpid
wait_state "$S" idle
"$FACET" measure --sample F --socket "$S" >"$T/m.txt" 2>&1; rc=$?
check "failing all-off: the measurement fails (rc $rc)" [ "$rc" -ne 0 ]
st=$("$FACET" status --json --socket "$S")
state=$(jget state <<<"$st"); fault=$(jget fault <<<"$st")
echo "     state $state, fault: $fault"
check "  facetd is in fault" [ "$state" = fault ]
check "  the reason names the lights" grep -q '^lights: .*switching all off failed' <<<"$fault"
check "  retried: idle again after the re-open" wait_state "$S" idle 100
"$FACET" measure --sample G --socket "$S" >"$T/g.txt" 2>&1; rc=$?
[ $rc -eq 0 ] || { sed 's/^/     /' "$T/g.txt"; tail -n 20 "$T/small/facetd.log" | sed 's/^/     log: /'; }
check "  and the next measurement succeeds (rc $rc)" [ "$rc" -eq 0 ]
check "  the fault was logged" grep -q 'lights: .*switching all off failed' "$T/small/facetd.log"
stop $pid
finish
