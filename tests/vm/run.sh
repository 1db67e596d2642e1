#!/bin/bash
# VM tier: facet's v4l2 and gpiod drivers against the real kernel drivers
# vivid and gpio-sim, in Debian's stock kernel booted under QEMU (TCG).
#   tests/vm/run.sh [BUILD]      (make check-vm runs it with BUILD=build)
# Environment:
#   FACET_VM_CACHE    downloads and built modules (default ~/.cache/facet-vm)
#   FACET_VM_TIMEOUT  seconds the guest may run (default 420)
#   FACET_VM_BREAK    reverse | leave-on: run a deliberately broken light
#                     sequence; the GPIO checks must then fail
#   FACET_VM_REQUIRE  1: a skipped tier (no QEMU, no kernel) exits 1
# Last line: "N passed, N failed, N skipped". Exit 0 unless something failed.
set -u -o pipefail

ROOT=$(cd "$(dirname "$0")/../.." && pwd)
BUILD=${1:-build}
case "$BUILD" in /*) ;; *) BUILD="$ROOT/$BUILD" ;; esac
CACHE=${FACET_VM_CACHE:-$HOME/.cache/facet-vm}
TIMEOUT=${FACET_VM_TIMEOUT:-420}
OUT="$BUILD/vm"
T0=$(date +%s)
HOST_PASS=0 HOST_FAIL=0 HOST_SKIP=0

say() { echo "vm: $*"; }
host_skip() { echo "VMTEST SKIP $1: $2"; HOST_SKIP=$((HOST_SKIP + 1)); }
host_fail() { echo "VMTEST FAIL $1: $2"; HOST_FAIL=$((HOST_FAIL + 1)); }
summary() {
	echo "$1 passed, $2 failed, $3 skipped"
	exit "$4"
}
# The whole tier cannot run here: say why, count it as skipped.
skip_all() {
	echo "VMTEST SKIP vm-tier: $1"
	if [ "${FACET_VM_REQUIRE:-0}" = 1 ]; then summary 0 1 1 1; fi
	summary 0 0 1 0
}

WORK=$(mktemp -d "${TMPDIR:-/tmp}/facet-vm.XXXXXX") || exit 1
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$CACHE" "$OUT" || skip_all "cannot create $CACHE or $OUT"

# ---- host packages ---------------------------------------------------------
PKGS="qemu-system-x86 linux-image-amd64 busybox-static cpio kmod v4l-utils xz-utils"
need_install() {
	command -v qemu-system-x86_64 >/dev/null && command -v cpio >/dev/null && command -v xz >/dev/null &&
		command -v modprobe >/dev/null && command -v v4l2-ctl >/dev/null &&
		[ -x /bin/busybox ] && file_static /bin/busybox && find_kernel >/dev/null
}
file_static() { ! ldd "$1" >/dev/null 2>&1; }
# Newest kernel that has both an image under /boot and vivid.
find_kernel() {
	local k
	for k in $(ls -1 /lib/modules 2>/dev/null | sort -rV); do
		if [ -r "/boot/vmlinuz-$k" ] &&
			[ -n "$(find "/lib/modules/$k" -name 'vivid.ko*' -print -quit 2>/dev/null)" ]; then
			echo "$k"
			return 0
		fi
	done
	return 1
}
if ! need_install; then
	if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
		skip_all "needs $PKGS (not root or no apt-get: cannot install them)"
	fi
	say "installing $PKGS"
	if ! DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $PKGS \
		>"$WORK/apt.log" 2>&1; then
		tail -3 "$WORK/apt.log"
		skip_all "apt-get install $PKGS failed"
	fi
	need_install || skip_all "after installing $PKGS: no usable qemu, busybox or kernel"
fi
K=$(find_kernel)
KVER=$(dpkg-query -W -f='${Version}' "linux-image-$K" 2>/dev/null)
say "kernel $K ($KVER), cache $CACHE"

# ---- gpio-sim + irq_sim, out of tree (not in any Debian kernel config) -----
MODDIR="$CACHE/modules-$K"
build_gpio_sim() {
	local debs="$CACHE/debs-$K" x="$CACHE/src-$K" mm common kb hdr src m
	mm=$(echo "$K" | cut -d. -f1,2)
	common="linux-headers-${K%-*}-common"
	kb="linux-kbuild-$mm"
	mkdir -p "$debs" "$x" "$WORK/mod"
	if ! ls "$debs"/linux-source-"$mm"_*.deb >/dev/null 2>&1; then
		say "downloading kernel headers and source for gpio-sim ($KVER)"
		(cd "$debs" && apt-get download "linux-headers-$K=$KVER" "$common=$KVER" \
			"$kb=$KVER" "linux-source-$mm=$KVER") >"$WORK/dl.log" 2>&1 ||
			{ tail -3 "$WORK/dl.log"; return 2; }
	fi
	for d in "$debs"/*.deb; do
		case "$d" in *linux-source*) ;; *) dpkg-deb -x "$d" "$x" || return 1 ;; esac
	done
	hdr="$x/usr/src/linux-headers-$K"
	# The headers' Makefile includes the -common one by absolute path.
	sed -i "s#^include /usr/src/#include $x/usr/src/#" "$hdr/Makefile"
	src="linux-source-$mm"
	dpkg-deb --fsys-tarfile "$debs"/linux-source-"$mm"_*.deb |
		tar -xO "./usr/src/$src.tar.xz" | xz -dc | tar -x -C "$WORK/mod" \
		"$src/drivers/gpio/gpio-sim.c" "$src/drivers/gpio/gpiolib.h" "$src/kernel/irq/irq_sim.c" ||
		return 1
	m="$WORK/mod"
	cp "$m/$src/drivers/gpio/gpio-sim.c" "$m/$src/drivers/gpio/gpiolib.h" "$m/"
	# irq_to_desc() is not exported to modules; generic_handle_irq() does
	# the same for a simple irq.
	sed 's/handle_simple_irq(irq_to_desc(irqnum))/generic_handle_irq(irqnum)/' \
		"$m/$src/kernel/irq/irq_sim.c" >"$m/irq_sim_core.c"
	printf '#include "irq_sim_core.c"\n#include <linux/module.h>\nMODULE_LICENSE("GPL");\n' \
		>"$m/irq_sim_mod.c"
	echo 'obj-m := irq_sim_mod.o gpio-sim.o' >"$m/Kbuild"
	make -C "$hdr" M="$m" -j2 modules >"$WORK/kbuild.log" 2>&1 || { tail -5 "$WORK/kbuild.log"; return 1; }
	mkdir -p "$MODDIR.tmp" && cp "$m/gpio-sim.ko" "$m/irq_sim_mod.ko" "$MODDIR.tmp/" &&
		rm -rf "$MODDIR" && mv "$MODDIR.tmp" "$MODDIR" || return 1
	# The unpacked headers (85 MB) are only needed to build again; the
	# packages stay in the cache.
	rm -rf "$x"
}
# build_once NAME KO FUNC: runs FUNC unless KO is cached; 1 when NAME is
# usable (built or cached), 0 after a failed build (counted) or download.
build_once() {
	[ -f "$2" ] && return 1
	"$3"
	case $? in
	0) say "built $1 for $K"; return 1 ;;
	2) host_skip "$1" "cannot download its source or the $K headers (network?)" ;;
	*) host_fail "$1" "out-of-tree build failed" ;;
	esac
	return 0
}
build_once gpio-sim "$MODDIR/gpio-sim.ko" build_gpio_sim
HAVE_GPIOSIM=$?

# ---- v4l2loopback, out of tree, from Debian's v4l2loopback-dkms source -----
# Built like gpio-sim, against the same kernel headers, with one control
# added: V4L2_CID_EXPOSURE_ABSOLUTE, which facet's v4l2 driver sets on the
# capture side and the closed loop's simulated sensor (vm_loop) reads on
# the output side.
LOOPKO="$CACHE/loopback-$K/v4l2loopback.ko"
build_loopback() {
	local debs="$CACHE/debs-$K" x="$WORK/loophdr" m="$WORK/loop" hdr src d
	mkdir -p "$debs" "$x" "$m"
	if ! ls "$debs"/v4l2loopback-dkms_*.deb >/dev/null 2>&1; then
		say "downloading v4l2loopback-dkms (source)"
		(cd "$debs" && apt-get download v4l2loopback-dkms) >"$WORK/dl2.log" 2>&1 ||
			{ tail -3 "$WORK/dl2.log"; return 2; }
	fi
	ls "$debs"/linux-headers-"$K"_*.deb >/dev/null 2>&1 || return 2   # fetched for gpio-sim
	for d in "$debs"/linux-headers-*.deb "$debs"/linux-kbuild-*.deb; do
		dpkg-deb -x "$d" "$x" || return 1
	done
	hdr="$x/usr/src/linux-headers-$K"
	sed -i "s#^include /usr/src/#include $x/usr/src/#" "$hdr/Makefile"
	dpkg-deb -x "$(ls "$debs"/v4l2loopback-dkms_*.deb | head -1)" "$WORK/loopsrc" || return 1
	src=$(ls -d "$WORK"/loopsrc/usr/src/v4l2loopback-* | head -1)
	cp "$src"/*.c "$src"/*.h "$m/" || return 1
	sed -i 's#^\([[:space:]]*\)v4l2_ctrl_new_custom(hdl, &v4l2loopback_ctrl_timeoutimageio, NULL);#&\n\1v4l2_ctrl_new_std(hdl, NULL, V4L2_CID_EXPOSURE_ABSOLUTE, 1, 10000, 1, 100);#' \
		"$m/v4l2loopback.c"
	grep -q 'V4L2_CID_EXPOSURE_ABSOLUTE, 1, 10000' "$m/v4l2loopback.c" || { echo "    cannot add the exposure control"; return 1; }
	echo 'obj-m := v4l2loopback.o' >"$m/Kbuild"
	make -C "$hdr" M="$m" -j2 modules >"$WORK/kbuild2.log" 2>&1 || { tail -5 "$WORK/kbuild2.log"; return 1; }
	mkdir -p "$(dirname "$LOOPKO")" && cp "$m/v4l2loopback.ko" "$LOOPKO.tmp" && mv "$LOOPKO.tmp" "$LOOPKO" || return 1
	rm -rf "$x"
}
build_once v4l2loopback "$LOOPKO" build_loopback
HAVE_LOOP=$?

# ---- libgpiod 2.x from trixie, downloaded only (nothing installed) ---------
GPIOD2="$CACHE/libgpiod2"
fetch_gpiod2() {
	local a="$CACHE/apt-trixie" opts
	mkdir -p "$a/lists/partial" "$a/cache/archives/partial" "$a/debs"
	echo 'deb http://deb.debian.org/debian trixie main' >"$a/sources.list"
	: >"$a/status"
	opts=(-o "Dir::Etc::sourcelist=$a/sources.list" -o Dir::Etc::sourceparts=/nonexistent
		-o "Dir::State::Lists=$a/lists" -o "Dir::Cache=$a/cache" -o "Dir::State::status=$a/status"
		-o APT::Sandbox::User=root -o Debug::NoLocking=1)
	apt-get "${opts[@]}" update >"$WORK/apt2.log" 2>&1 &&
		(cd "$a/debs" && rm -f ./*.deb && apt-get "${opts[@]}" download libgpiod-dev libgpiod3) \
			>>"$WORK/apt2.log" 2>&1 || { tail -3 "$WORK/apt2.log"; return 1; }
	rm -rf "$GPIOD2.tmp" && mkdir -p "$GPIOD2.tmp"
	for d in "$a"/debs/*.deb; do dpkg-deb -x "$d" "$GPIOD2.tmp" || return 1; done
	rm -rf "$GPIOD2" && mv "$GPIOD2.tmp" "$GPIOD2"
}
GPIOD2_A="$GPIOD2/usr/lib/x86_64-linux-gnu/libgpiod.a"
if [ ! -f "$GPIOD2_A" ]; then
	say "fetching libgpiod 2.x (-dev) from Debian trixie"
	fetch_gpiod2 || true
fi

# ---- guest programs ----------------------------------------------------------
# Compiler flags and libraries exactly as the Makefile has them.
# build-san (make SAN=1): the guest programs get the same sanitizers.
SAN=0
[ "$(basename "$BUILD")" = build-san ] && SAN=1
make_var() {
	make -s --no-print-directory -C "$ROOT" -f Makefile -f - BUILD="$BUILD" SAN=$SAN print-var <<-EOF 2>/dev/null
	print-var: ; @echo \$($1)
	EOF
}
WARN=$(make_var WARN)
LIBS=$(make_var LIBS)
SANF=$(make_var SANFLAGS)
CF="-std=c17 -O2 -g -pthread -I$ROOT -D_GNU_SOURCE $WARN $SANF"
LIB="$BUILD/libfacet.a"
# drivers/camera.c and lights.c reference the optional drivers' ops weakly;
# a weak reference does not pull an archive member, so ask for them.
FORCE="-Wl,-u,facet_camera_v4l2_ops -Wl,-u,facet_light_gpiod_ops"
LINK="g++ -pthread -Wl,--as-needed $SANF $FORCE"
has_sym() { [ -f "$LIB" ] && nm -g --defined-only "$LIB" 2>/dev/null | grep -c " $1\$" >/dev/null; }
cc_log() { # out srcs/objs... : compile or link, keep the log
	if ! "$@" >"$WORK/cc.log" 2>&1; then sed 's/^/    /' "$WORK/cc.log" | head -20; return 1; fi
}
rm -f "$OUT"/vm_*
build_guest() {
	cc_log gcc $CF -o "$OUT/vm_gpiowatch" "$ROOT/tests/vm/vm_gpiowatch.c" "$ROOT/common/parse.c" ||
		{ host_fail vm-build "vm_gpiowatch does not compile"; return; }
	cc_log gcc $CF -o "$OUT/vm_result" "$ROOT/tests/vm/vm_result.c" "$ROOT/common/parse.c" -ljansson ||
		host_fail vm-build "vm_result does not compile"
	if ! has_sym facet_camera_v4l2_ops; then
		host_skip v4l2-driver "facet_camera_v4l2_ops not in $LIB (drivers/v4l2.c not built yet)"
	elif ! cc_log gcc $CF -c -o "$WORK/vm_cam.o" "$ROOT/tests/vm/vm_cam.c" ||
		! cc_log $LINK -o "$OUT/vm_cam" "$WORK/vm_cam.o" "$LIB" $LIBS; then
		host_fail vm-build "vm_cam does not build against $LIB"
	fi
	if has_sym facet_camera_v4l2_ops && has_sym facet_light_gpiod_ops &&
		{ ! cc_log gcc $CF -c -o "$WORK/vm_loop.o" "$ROOT/tests/vm/vm_loop.c" ||
		  ! cc_log $LINK -o "$OUT/vm_loop" "$WORK/vm_loop.o" "$LIB" $LIBS; }; then
		host_fail vm-build "vm_loop does not build against $LIB"
	fi
	cc_log gcc $CF -c -o "$WORK/vm_lights.o" "$ROOT/tests/vm/vm_lights.c" ||
		{ host_fail vm-build "vm_lights does not compile"; return; }
	if ! has_sym facet_light_gpiod_ops; then
		host_skip gpiod-driver "facet_light_gpiod_ops not in $LIB (drivers/gpiod.c not built)"
		return
	fi
	cc_log $LINK -o "$OUT/vm_lights_v1" "$WORK/vm_lights.o" "$LIB" $LIBS ||
		host_fail vm-build "vm_lights_v1 does not link against $LIB"
	build_gpiod2
}
# The v2 backend: drivers/gpiod.c + gpiod_v2.c against trixie's headers and
# static libgpiod.a, linked ahead of libfacet.a (whose v1 objects then stay out).
build_gpiod2() {
	local v2inc="$GPIOD2/usr/include"
	if [ ! -f "$GPIOD2_A" ]; then
		host_skip gpiod2-build "no libgpiod 2.x package (download failed)"; return
	fi
	if [ ! -f "$ROOT/drivers/gpiod_v2.c" ]; then
		host_skip gpiod2-build "drivers/gpiod_v2.c does not exist yet"; return
	fi
	cc_log gcc $CF -DFACET_HAVE_GPIOD=1 -DFACET_GPIOD_MAJOR=2 -I"$v2inc" -c \
		-o "$WORK/gpiod2.o" "$ROOT/drivers/gpiod.c" &&
		cc_log gcc $CF -DFACET_HAVE_GPIOD=1 -DFACET_GPIOD_MAJOR=2 -I"$v2inc" -c \
			-o "$WORK/gpiod2_v2.o" "$ROOT/drivers/gpiod_v2.c" &&
		cc_log $LINK -o "$OUT/vm_lights_v2" "$WORK/vm_lights.o" \
			"$WORK/gpiod2.o" "$WORK/gpiod2_v2.o" "$LIB" "$GPIOD2_A" ${LIBS//-lgpiod/} ||
		{ host_fail gpiod2-build "drivers/gpiod.c + gpiod_v2.c do not build against libgpiod 2.x"; return; }
	HOST_PASS=$((HOST_PASS + 1))
	echo "VMTEST PASS gpiod2-build (libgpiod $(sed -n 's/^Version: //p' \
		"$GPIOD2/usr/lib/x86_64-linux-gnu/pkgconfig/libgpiod.pc"), static)"
}
build_guest

# ---- initramfs ---------------------------------------------------------------
R="$WORK/root"
mkdir -p "$R"/{bin,usr/bin,proc,sys,dev,tmp,vm,modules,etc}
cp /bin/busybox "$R/bin/busybox" && ln -s busybox "$R/bin/sh"
cp "$ROOT/tests/vm/init.sh" "$R/init" && chmod 755 "$R/init"
# A binary and the shared libraries it loads, at the same paths.
add_bin() { # src dest
	cp "$1" "$R$2" || return 1
	ldd "$1" 2>/dev/null | awk '/=> \// { print $3 } /^\t\/lib/ { print $1 }' | while read -r l; do
		[ -e "$R$l" ] || { mkdir -p "$R$(dirname "$l")" && cp -L "$l" "$R$l"; }
	done
}
add_bin "$(command -v v4l2-ctl)" /usr/bin/v4l2-ctl
for b in "$OUT"/vm_*; do [ -x "$b" ] && add_bin "$b" "/vm/$(basename "$b")"; done
for b in facet facetd; do [ -x "$BUILD/$b" ] && add_bin "$BUILD/$b" "/vm/$b"; done
[ -f "$ROOT/tests/vm/measure.sh" ] && cp "$ROOT/tests/vm/measure.sh" "$R/vm/measure.sh" &&
	chmod 755 "$R/vm/measure.sh"
# Kernel modules, flat, with the order insmod needs them in.
mod_list() { # list-file modules...
	local list="$R/modules/$1" m p
	shift
	: >"$list"
	for m in "$@"; do
		modprobe -S "$K" --show-depends "$m" 2>/dev/null | awk '$1 == "insmod" { print $2 }' |
			while read -r p; do
				[ -e "$R/modules/$(basename "$p")" ] || cp "$p" "$R/modules/"
				grep -qx "$(basename "$p")" "$list" || basename "$p" >>"$list"
			done
	done
}
mod_list vivid.list vivid
mod_list gpio.list configfs
mod_list loop.list videodev
if [ "$HAVE_LOOP" = 1 ]; then
	cp "$LOOPKO" "$R/modules/" && echo v4l2loopback.ko >>"$R/modules/loop.list"
fi
if [ "$HAVE_GPIOSIM" = 1 ]; then
	cp "$MODDIR/irq_sim_mod.ko" "$MODDIR/gpio-sim.ko" "$R/modules/"
	printf 'irq_sim_mod.ko\ngpio-sim.ko\n' >>"$R/modules/gpio.list"
fi
(cd "$R" && find . | cpio -o -H newc --quiet | gzip -1) >"$WORK/initrd.gz" ||
	skip_all "cannot build the initramfs"
say "initramfs $(du -k "$WORK/initrd.gz" | cut -f1) KiB, prepared in $(($(date +%s) - T0)) s"

# ---- boot --------------------------------------------------------------------
APPEND="console=ttyS0 quiet panic=-1"
[ -n "${FACET_VM_BREAK:-}" ] && APPEND="$APPEND facet_break=$FACET_VM_BREAK"
LOG="$OUT/console.log"
T1=$(date +%s)
timeout --kill-after=5 "$TIMEOUT" qemu-system-x86_64 -accel tcg -m 1024 -smp 2 -nographic \
	-no-reboot -kernel "/boot/vmlinuz-$K" -initrd "$WORK/initrd.gz" -append "$APPEND" \
	</dev/null >"$LOG" 2>&1
QRC=$?
# The console carries the firmware's terminal escapes and CRs: strip them.
tr -d '\r' <"$LOG" | sed -E 's/\x1b(\[[0-9;?]*[a-zA-Z]|c)//g' >"$OUT/console.txt"
LOG="$OUT/console.txt"
grep -E '^(VMTEST|    |closed loop:)' "$LOG" | grep -v '^VMTEST END'
if [ $QRC = 124 ] || [ $QRC = 137 ]; then
	host_fail vm-boot "guest did not finish within ${TIMEOUT} s (console: $LOG)"
elif ! grep -q '^VMTEST END' "$LOG"; then
	if [ $QRC != 0 ] && ! grep -q VMTEST "$LOG"; then
		tail -5 "$LOG"
		skip_all "qemu-system-x86_64 could not run (exit $QRC)"
	fi
	host_fail vm-boot "guest stopped before the end (qemu exit $QRC; console: $LOG)"
fi
say "guest ran $(($(date +%s) - T1)) s; total $(($(date +%s) - T0)) s"
P=$(grep -c '^VMTEST PASS' "$LOG")
F=$(grep -c '^VMTEST FAIL' "$LOG")
S=$(grep -c '^VMTEST SKIP' "$LOG")
P=$((P + HOST_PASS)) F=$((F + HOST_FAIL)) S=$((S + HOST_SKIP))
summary "$P" "$F" "$S" "$([ "$F" = 0 ] && echo 0 || echo 1)"
