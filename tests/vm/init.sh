#!/bin/sh
# /init of the VM tier's initramfs (busybox sh; built by tests/vm/run.sh).
# Loads vivid and gpio-sim, runs facet's guest programs against them and
# prints one line per check on the serial console:
#   VMTEST PASS|FAIL|SKIP name [reason]
# then "VMTEST END" and powers off. run.sh turns these into the summary.
/bin/busybox mount -t proc proc /proc
/bin/busybox --install -s /bin
export PATH=/bin:/usr/bin:/vm
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
mount -t tmpfs tmp /tmp
mount -t debugfs none /sys/kernel/debug 2>/dev/null
mount -t tracefs none /sys/kernel/tracing 2>/dev/null
exec </dev/console >/dev/console 2>&1

pass() { echo "VMTEST PASS $1"; }
fail() { echo "VMTEST FAIL $1: $2"; }
skip() { echo "VMTEST SKIP $1: $2"; }
# Guest programs print indented so the summary only counts VMTEST lines.
indent() { sed 's/^/    /'; }

# A deliberately broken run for the "breaking it must show" check.
for a in $(cat /proc/cmdline); do
	case "$a" in facet_break=*) export FACET_VM_BREAK="${a#facet_break=}";; esac
done

load_modules() { # listfile
	while read -r ko; do
		[ -n "$ko" ] || continue
		insmod "/modules/$ko" 2>&1 | indent
		grep -q "^$(basename "$ko" .ko | tr - _) " /proc/modules || return 1
	done < "$1"
}

# ---- V4L2: facet's v4l2 driver against vivid -----------------------------
HAVE_VIDEO=0
if load_modules /modules/vivid.list; then
	i=0
	while [ ! -e /dev/video0 ] && [ $i -lt 50 ]; do usleep 100000; i=$((i + 1)); done
	if [ -e /dev/video0 ]; then HAVE_VIDEO=1; pass vivid-loaded
	else fail vivid-loaded "no /dev/video0 after loading vivid"; fi
else
	fail vivid-loaded "insmod failed (see above)"
fi

run_cam() { # name args...
	name=$1; shift
	if [ -n "${FACET_VM_BREAK:-}" ]; then skip "$name" "broken-driver run: GPIO checks only"; return; fi
	if [ ! -x /vm/vm_cam ]; then skip "$name" "vm_cam not built (facet's v4l2 driver missing)"; return; fi
	if [ $HAVE_VIDEO = 0 ]; then skip "$name" "no /dev/video0"; return; fi
	if timeout 60 vm_cam "$@" > /tmp/out 2>&1; then r=0; else r=$?; fi
	indent < /tmp/out
	if [ $r = 0 ]; then pass "$name"; else fail "$name" "vm_cam $* exit $r"; fi
}

# Selects vivid's HDMI input with the progressive CTA-861 timing of this
# size and pixel clock (Hz); prints why when it cannot.
hdmi_timing() { # width height pixelclock
	out=$(v4l2-ctl -d /dev/video0 -i 3 2>&1) || { echo "$out" | indent; return 1; }
	idx=$(v4l2-ctl -d /dev/video0 --list-dv-timings | awk -v W="$1" -v H="$2" -v PC="$3" '
		/Index:/ { i = $2; w = 0; h = 0; p = 0 }
		/Active width:/ { w = ($3 == W) }
		/Active height:/ { h = ($3 == H) }
		/Frame format: progressive/ { p = 1 }
		/Pixelclock:/ { if (w && h && p && $2 == PC && !found) { print i; found = 1 } }')
	[ -n "$idx" ] || { v4l2-ctl -d /dev/video0 --list-dv-timings 2>&1 | head -20 | indent; return 1; }
	v4l2-ctl -d /dev/video0 --set-dv-bt-timings "index=$idx" 2>&1 | indent
}

v4l2-ctl -d /dev/video0 -i 0 >/dev/null 2>&1
run_cam v4l2-basic-grey basic 700 500 mono8
run_cam v4l2-basic-y16 basic 640 480 mono16
# 60 fps from vivid's HDMI input. Asserted: rising sequence numbers, and at
# 640x480 facet takes at least half of the frames vivid made (by sequence
# number). The rates themselves are measured and reported: under
# TCG on a loaded host they measure the emulator as much as facet.
if [ $HAVE_VIDEO = 1 ] && hdmi_timing 640 480 25175000; then
	run_cam v4l2-fps-hdmi-480p60 fps 4 640 480 mono8 0.5
else
	skip v4l2-fps-hdmi-480p60 "could not select vivid's HDMI input at 640x480p60"
fi
if [ $HAVE_VIDEO = 1 ] && hdmi_timing 1920 1080 148500000; then
	run_cam v4l2-fps-hdmi-1080p60 fps 4 1920 1080 mono8 0
else
	skip v4l2-fps-hdmi-1080p60 "could not select vivid's HDMI input at 1080p60"
fi
v4l2-ctl -d /dev/video0 -i 0 >/dev/null 2>&1

# ---- GPIO: facet's gpiod driver against gpio-sim ------------------------
GS=/sys/kernel/config/gpio-sim/facet
HAVE_GPIO=0
if load_modules /modules/gpio.list; then
	mount -t configfs none /sys/kernel/config 2>/dev/null
	mkdir -p $GS/bank0 && echo 8 > $GS/bank0/num_lines && echo facet-leds > $GS/bank0/label
	for k in 0 1 2 3 4 5 6 7; do mkdir $GS/bank0/line$k && echo "led$k" > $GS/bank0/line$k/name; done
	echo 1 > $GS/live
	CHIP=$(cat $GS/bank0/chip_name 2>/dev/null)
	DEV=$(cat $GS/dev_name 2>/dev/null)
	SIM=/sys/devices/platform/$DEV/$CHIP
	if [ -n "$CHIP" ] && [ -e "$SIM/sim_gpio0/value" ]; then
		HAVE_GPIO=1
		# LED L3 (offset 2) is active low: its board pull-up keeps it off
		# while no one drives it, as on a real bench.
		echo pull-up > $SIM/sim_gpio2/pull
		pass "gpio-sim-live $CHIP"
	else
		fail gpio-sim-live "no gpio-sim chip after configuring $GS"
	fi
else
	fail gpio-sim-live "insmod failed (see above)"
fi
# Global GPIO number of offset 0 (the tracepoint names lines by it).
BASE=
for d in /sys/class/gpio/gpiochip*; do
	[ "$(cat $d/label 2>/dev/null)" = facet-leds ] && BASE=$(cat $d/base)
done
TR=/sys/kernel/tracing

# Lights in configured order: offsets 3, 0, 2 (active low), 5; the unused
# lines 1, 4, 6, 7 are watched too and must never light.
SPEC_OFFSETS="3,0,2:al,5"
SPEC_NAMES="led3,led0,led2:al,led5"
WATCH="$SIM/sim_gpio3/value $SIM/sim_gpio0/value $SIM/sim_gpio2/value:al $SIM/sim_gpio5/value
       $SIM/sim_gpio1/value $SIM/sim_gpio4/value $SIM/sim_gpio6/value $SIM/sim_gpio7/value"

trace_start() {
	[ -n "$BASE" ] && [ -e $TR/events/gpio/gpio_value/enable ] || return 0
	echo 0 > $TR/tracing_on; echo > $TR/trace
	echo 1 > $TR/events/gpio/gpio_value/enable; echo 1 > $TR/tracing_on
}

# The last value facet drove on each LED line before releasing it (from
# the kernel's gpio_value tracepoint: gpio-sim forgets it on release)
# must be the LED's off level.
trace_last_off() {
	[ -n "$BASE" ] && [ -e $TR/events/gpio/gpio_value/enable ] || { echo "no tracefs"; return 0; }
	echo 0 > $TR/tracing_on
	awk -v base="$BASE" '
		/gpio_value:/ { for (i = 1; i <= NF; i++) if ($i == "gpio_value:") {
			if ($(i + 2) == "set") last[$(i + 1) - base] = $(i + 3) } }
		END {
			off[3] = 0; off[0] = 0; off[2] = 1; off[5] = 0; bad = 0; n = 0
			for (o in off) if (o in last) { n++; if (last[o] != off[o]) { print "line " o " left at " last[o]; bad = 1 } }
			if (n == 0) { print "no gpio_value events traced"; bad = 1 }
			if (!bad) print "last driven value off on " n " lines"
			exit bad }' $TR/trace
}

# A program that ignores its stop must not hang the VM: SIGKILL after 30 s.
# Interrupt mid-sequence, whatever the host's load: after the n-th switch-on.
wait_ons() { # n
	i=0
	while [ "$(grep -c '^VMLIGHTS on' /tmp/out)" -lt "$1" ] && [ $i -lt 100 ] && kill -0 $p 2>/dev/null; do
		usleep 100000; i=$((i + 1))
	done
}
dog=
watchdog() { (sleep 30; kill -KILL "$1" 2>/dev/null) & dog=$!; }

run_gpio() { # name program cycles(0=prefix) lights-args... ; env from caller
	name=$1; prog=$2; cyc=$3; shift 3
	if [ ! -x "/vm/$prog" ]; then skip "$name" "$prog not built (facet's gpiod driver missing)"; return; fi
	if [ $HAVE_GPIO = 0 ]; then skip "$name" "no gpio-sim"; return; fi
	rm -f /tmp/stop
	if [ "$cyc" = 0 ]; then wopt="-p"; else wopt="-c $cyc"; fi
	# shellcheck disable=SC2086
	vm_gpiowatch $wopt -o 0,1,2,3 -s /tmp/stop $WATCH > /tmp/watch 2>&1 &
	wpid=$!
	usleep 200000
	trace_start
	case "$1" in
	seq) VM_CYCLES=$cyc "$prog" "$@" > /tmp/out 2>&1; r=$?; want=0 ;;
	term) "$prog" "$@" > /tmp/out 2>&1 & p=$!; watchdog $p; wait_ons 6; kill -TERM $p
		wait $p; r=$?; want=0 ;;
	camfail) "$prog" "$@" > /tmp/out 2>&1 & p=$!; watchdog $p; wait_ons 6
		v4l2-ctl -d /dev/video0 -c disconnect=1 >> /tmp/out 2>&1; wait $p; r=$?; want=3 ;;
	esac
	[ -n "$dog" ] && kill $dog 2>/dev/null; dog=
	usleep 200000
	touch /tmp/stop; wait $wpid; w=$?
	last=$(trace_last_off); t=$?
	grep -v '^VMLIGHTS on' /tmp/out | indent; grep -v '^WATCH [0-9]' /tmp/watch | indent
	echo "trace: $last" | indent
	if [ $r != $want ]; then fail "$name" "$prog $1 exit $r, expected $want"; grep '^WATCH [0-9]' /tmp/watch | head -20 | indent
	elif [ $w != 0 ]; then fail "$name" "$(grep 'WATCH FAIL' /tmp/watch | head -1)"; grep '^WATCH [0-9]' /tmp/watch | head -20 | indent
	elif [ $t != 0 ]; then fail "$name" "$last"
	else pass "$name"; fi
}

for v in 1 2; do
	prog=vm_lights_v$v
	VM_HOLD_MS=40 run_gpio "gpiod$v-seq-chipname" $prog 2 seq "$CHIP" "$SPEC_OFFSETS"
	VM_HOLD_MS=40 run_gpio "gpiod$v-seq-label" $prog 1 seq facet-leds "$SPEC_NAMES"
	VM_HOLD_MS=30 run_gpio "gpiod$v-sigterm" $prog 0 term "$CHIP" "$SPEC_OFFSETS"
done
# ---- closed loop: facet's v4l2 driver on v4l2loopback, gpiod on gpio-sim --
# vm_loop's simulated sensor paints each frame by the LED gpio-sim says was
# lit during its exposure; every frame facet keeps must show its own label.
# Lines 1, 4, 6, 7 (unused above). One line "closed loop: N frames kept, M
# mislabelled, R rejected as stale" on the console; with the freshness rule
# off the same loop must mislabel.
closed_loop() {
	if [ ! -x /vm/vm_loop ]; then skip closed-loop "vm_loop not built"; return; fi
	if [ $HAVE_GPIO = 0 ]; then skip closed-loop "no gpio-sim"; return; fi
	if ! grep -qx v4l2loopback.ko /modules/loop.list 2>/dev/null; then
		skip closed-loop "v4l2loopback not built"; return
	fi
	while read -r ko; do
		case "$ko" in
		v4l2loopback.ko) insmod /modules/$ko video_nr=9 max_buffers=2 card_label=facet-loop 2>&1 | indent ;;
		*) grep -q "^$(basename "$ko" .ko | tr - _) " /proc/modules || insmod "/modules/$ko" 2>&1 | indent ;;
		esac
	done < /modules/loop.list
	i=0
	while [ ! -e /dev/video9 ] && [ $i -lt 50 ]; do usleep 100000; i=$((i + 1)); done
	if [ ! -e /dev/video9 ]; then fail closed-loop "no /dev/video9 after loading v4l2loopback"; return; fi
	t0=$(date +%s)
	timeout 240 vm_loop /dev/video9 "$CHIP" "$SIM" 1,4,6,7 41 > /tmp/loop 2>&1; r=$?
	grep -v '^closed loop:' /tmp/loop | indent
	line=$(grep '^closed loop:' /tmp/loop)
	echo "$line"
	echo "$(grep '^switches' /tmp/loop), $(($(date +%s) - t0)) s" | indent
	set -- $line
	n=$3 m=$6 sw=$(awk '/^switches/ { print $2 + 0 }' /tmp/loop) ch=$(awk '/^switches/ { print $5 + 0 }' /tmp/loop)
	if [ $r != 0 ]; then fail closed-loop "vm_loop exit $r"
	elif [ "${n:-0}" -lt 2000 ] || [ "${sw:-0}" -lt 200 ] || [ "${ch:-0}" -lt 50 ]; then
		fail closed-loop "too little: $n frames, $sw switches, $ch exposure changes"
	elif [ "$m" != 0 ]; then fail closed-loop "$m frames mislabelled"
	else pass "closed-loop $n frames, 0 mislabelled"; fi
	timeout 60 vm_loop /dev/video9 "$CHIP" "$SIM" 1,4,6,7 3 off > /tmp/loop 2>&1; r=$?
	sed 's/^closed loop:/rule off:/' /tmp/loop | indent
	m=$(awk '/^closed loop:/ { print $6 + 0 }' /tmp/loop)
	if [ $r != 0 ]; then fail closed-loop-rule-off "vm_loop exit $r"
	elif [ "${m:-0}" -gt 0 ]; then pass "closed-loop-rule-off $m mislabelled"
	else fail closed-loop-rule-off "the freshness rule off mislabelled nothing: the loop cannot fail"; fi
}
if [ -n "${FACET_VM_BREAK:-}" ]; then skip closed-loop "broken-driver run: GPIO checks only"
else closed_loop; fi

# Whole measurements with facet's binaries (tests/vm/measure.sh).
if [ -n "${FACET_VM_BREAK:-}" ]; then skip measure "broken-driver run: GPIO checks only"
elif [ -f /vm/measure.sh ]; then . /vm/measure.sh; fi

# Last: vivid's disconnect control kills the camera for good.
if [ $HAVE_VIDEO = 1 ] && [ -z "${FACET_VM_BREAK:-}" ]; then
	VM_HOLD_MS=20 run_gpio gpiod1-camera-killed vm_lights_v1 0 camfail "$CHIP" "$SPEC_OFFSETS"
else
	skip gpiod1-camera-killed "no /dev/video0, or a broken-driver run"
fi

echo "VMTEST END"
poweroff -f
