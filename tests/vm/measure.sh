# Sourced by the VM tier's /init (tests/vm/init.sh): whole measurements in
# the guest with facet's own binaries, the v4l2 driver on vivid and the
# gpiod driver on gpio-sim, while vm_gpiowatch watches the LED lines.
#   facet record -c FILE -o DIR          (no daemon)
#   facetd -c FILE  +  facet measure     (the daemon over its socket)
# Checks mechanics (frame counts, LED order, counters, atomic result, LEDs
# off after SIGTERM), not roughness: the images are vivid's test pattern.

M=/tmp/measure
LIGHT_IDS=N,E,S,W

write_conf() {
	mkdir -p $M/out
	cat > $M/facet.conf <<-EOF
	[camera]
	driver = v4l2
	device = /dev/video0
	width = 640
	height = 480
	pixel_format = mono8
	bit_depth = 8
	saturation = 250
	exposures_us = 10000
	frames_per_exposure = 2
	fx = 600
	fy = 600
	cx = 319.5
	cy = 239.5
	f_number = 4
	position = 0, 0, 300
	look_at = 0, 0, 0
	up = 0, 1, 0
	[sample]
	refractive_index = 1.5
	roi = 288, 208, 64, 64
	[light N]
	position = 0, 150, 150
	gpio_chip = $CHIP
	gpio_line = 3
	[light E]
	position = 150, 0, 150
	gpio_chip = facet-leds
	gpio_line = led0
	[light S]
	position = 0, -150, 150
	gpio_chip = $CHIP
	gpio_line = 2
	active_low = true
	[light W]
	position = -150, 0, 150
	gpio_chip = $CHIP
	gpio_line = 5
	[acquisition]
	light_driver = gpiod
	settle_ms = 50
	dark_frames = true
	[fit]
	min_samples = 3
	[output]
	directory = $M/out
	save_frames = true
	[daemon]
	socket = $M/facetd.sock
	EOF
}

watch_start() { # cycles
	rm -f /tmp/stop
	# shellcheck disable=SC2086
	vm_gpiowatch -c "$1" -o 0,1,2,3 -s /tmp/stop -t 200 $WATCH > /tmp/watch 2>&1 &
	wpid=$!
	usleep 200000
	trace_start
}

watch_end() { # -> w, t, last
	usleep 200000
	touch /tmp/stop; wait $wpid; w=$?
	last=$(trace_last_off); t=$?
	grep -v '^WATCH [0-9]' /tmp/watch | indent; echo "trace: $last" | indent
}

measure_record() {
	rm -rf $M/rec
	watch_start 1
	timeout 150 facet record -c $M/facet.conf -o $M/rec > /tmp/out 2>&1; r=$?
	watch_end
	indent < /tmp/out
	if [ $r != 0 ]; then fail measure-record "facet record exit $r: $(tail -1 /tmp/out)"; return; fi
	vm_result frameset $M/rec $LIGHT_IDS 1 2 > /tmp/res 2>&1; v=$?
	indent < /tmp/res
	if [ $v != 0 ]; then fail measure-record "$(grep 'RESULT FAIL' /tmp/res | head -1)"
	elif [ $w != 0 ]; then fail measure-record "$(grep 'WATCH FAIL' /tmp/watch | head -1)"
	elif [ $t != 0 ]; then fail measure-record "$last"
	else pass measure-record; fi
}

# start_facetd CONF: facetd in the background (pid in $dpid), waiting up to
# 10 s for its control socket.
start_facetd() {
	rm -f $M/facetd.sock
	facetd -c "$1" > /tmp/facetd.log 2>&1 &
	dpid=$!
	i=0
	while [ ! -S $M/facetd.sock ] && [ $i -lt 100 ] && kill -0 $dpid 2>/dev/null; do
		usleep 100000; i=$((i + 1))
	done
}

measure_daemon() {
	rm -rf $M/out; mkdir -p $M/out
	start_facetd $M/facet.conf
	if [ ! -S $M/facetd.sock ]; then
		indent < /tmp/facetd.log
		fail measure-facetd "facetd did not open its socket"
		kill -KILL $dpid 2>/dev/null; return
	fi
	watch_start 1
	timeout 150 facet measure -c $M/facet.conf --sample vmtest > /tmp/out 2>&1; r=$?
	usleep 200000
	facet status -c $M/facet.conf --json > /tmp/status 2>&1
	kill -TERM $dpid; wait $dpid; dr=$?
	watch_end
	indent < /tmp/out
	tail -5 /tmp/facetd.log | indent
	# Exactly one result, under its final name: no temporaries left.
	# (facet.db* is the archive facetd keeps beside its results)
	n=$(ls -A $M/out | grep -v '^facet\.db' | wc -l)
	res=$(ls -d $M/out/*-vmtest 2>/dev/null | head -1)
	if [ $r != 0 ]; then fail measure-facetd "facet measure exit $r: $(tail -1 /tmp/out)"; return; fi
	if [ "$n" != 1 ] || [ -z "$res" ]; then
		ls -lA $M/out | indent
		fail measure-facetd "expected exactly one *-vmtest result in $M/out, found $n entries"; return
	fi
	vm_result result "$res" $LIGHT_IDS 1 2 > /tmp/res 2>&1; v=$?
	indent < /tmp/res
	grep -o '"measurements_ok": *[0-9]*' /tmp/status | indent
	if [ $v != 0 ]; then fail measure-facetd "$(grep 'RESULT FAIL' /tmp/res | head -1)"
	elif ! grep -q '"measurements_ok": *1' /tmp/status; then fail measure-facetd "status does not count 1 measurement"
	elif [ $dr != 0 ]; then fail measure-facetd "facetd exit $dr after SIGTERM, expected 0"
	elif [ $w != 0 ]; then fail measure-facetd "$(grep 'WATCH FAIL' /tmp/watch | head -1)"
	elif [ $t != 0 ]; then fail measure-facetd "$last"
	else pass measure-facetd; fi
}

# SIGTERM to facetd in the middle of a measurement's acquisition: facetd
# exits 0, the LEDs are off, and no result directory (nor temporary) is left.
measure_daemon_sigterm() {
	rm -rf $M/out; mkdir -p $M/out
	sed 's/^frames_per_exposure = 2/frames_per_exposure = 8/' $M/facet.conf > $M/long.conf
	start_facetd $M/long.conf
	rm -f /tmp/stop
	# shellcheck disable=SC2086
	vm_gpiowatch -p -o 0,1,2,3 -s /tmp/stop -t 200 $WATCH > /tmp/watch 2>&1 &
	wpid=$!
	usleep 200000
	trace_start
	facet measure -c $M/long.conf --sample vmterm > /tmp/out 2>&1 &
	cpid=$!
	# Wait until the second LED has come on (initial, L1 on, off, L2 on).
	i=0
	while [ "$(grep -c '^WATCH [0-9]' /tmp/watch)" -lt 4 ] && [ $i -lt 300 ]; do
		usleep 100000; i=$((i + 1))
	done
	kill -TERM $dpid; wait $dpid; dr=$?
	wait $cpid; cr=$?
	watch_end
	indent < /tmp/out
	tail -4 /tmp/facetd.log | indent
	n=$(ls -A $M/out | grep -v '^facet\.db' | wc -l)
	if [ $i -ge 300 ]; then fail measure-facetd-sigterm "the measurement never switched a second LED on"
	elif [ $dr != 0 ]; then fail measure-facetd-sigterm "facetd exit $dr after SIGTERM, expected 0"
	elif [ $cr = 0 ]; then fail measure-facetd-sigterm "facet measure exit 0 for an interrupted measurement"
	elif [ "$n" != 0 ]; then ls -lA $M/out | indent; fail measure-facetd-sigterm "$n entries left in $M/out"
	elif [ $w != 0 ]; then fail measure-facetd-sigterm "$(grep 'WATCH FAIL' /tmp/watch | head -1)"
	elif [ $t != 0 ]; then fail measure-facetd-sigterm "$last"
	else pass measure-facetd-sigterm; fi
}

if [ $HAVE_VIDEO = 0 ] || [ $HAVE_GPIO = 0 ]; then
	skip measure-record "needs vivid and gpio-sim"; skip measure-facetd "needs vivid and gpio-sim"
	skip measure-facetd-sigterm "needs vivid and gpio-sim"
else
	v4l2-ctl -d /dev/video0 -i 0 >/dev/null 2>&1
	write_conf
	if [ -x /vm/facet ]; then measure_record; else skip measure-record "no facet binary"; fi
	if [ -x /vm/facet ] && [ -x /vm/facetd ]; then measure_daemon; measure_daemon_sigterm
	else skip measure-facetd "no facetd or facet binary"; skip measure-facetd-sigterm "no facetd"; fi
fi
