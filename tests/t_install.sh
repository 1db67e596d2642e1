#!/bin/bash
# Installation and documentation: `make install DESTDIR=...`
# puts the binaries, units, man pages, documents and examples in place
# (examples under PREFIX/share/doc/facet/examples, the demo frame set not
# under /etc), the installed /etc/facet/facet.conf passes --check-config
# and reaches its frame set, `make uninstall DESTDIR=...` leaves nothing
# (an edited facet.conf stays), and every man page renders with `man -l`
# without warnings, with an EXAMPLES section and no literal backticks.
set -u
. "$(dirname "$0")/daemon_lib.sh"   # top, B, T, check, finish
build=$(basename "$B")
D=$T/dest
make -C "$top" -s install BUILD="$build" DESTDIR="$D" PREFIX=/usr >"$T/install.log" 2>&1; rc=$?
check "make install DESTDIR (rc $rc)" [ $rc -eq 0 ]
for f in usr/bin/facet usr/sbin/facetd usr/lib/systemd/system/facetd.service usr/lib/systemd/system/facetd.socket \
	usr/lib/sysusers.d/facet.conf usr/lib/tmpfiles.d/facet.conf usr/lib/udev/rules.d/60-facet-gpio.rules \
	usr/share/man/man1/facet.1 usr/share/man/man5/facet.conf.5 usr/share/man/man8/facetd.8 \
	usr/share/doc/facet/README.md usr/share/doc/facet/bench-setup.md usr/share/doc/facet/protocol.md \
	usr/share/doc/facet/examples/replay.conf usr/share/doc/facet/examples/v4l2-webcam.conf \
	usr/share/doc/facet/examples/gige-16.conf usr/share/doc/facet/examples/frames/frameset.json \
	etc/facet/facet.conf; do
	check "installed /$f" [ -s "$D/$f" ]
done
check "no frame set under /etc" [ -z "$(find "$D/etc" -name '*.png' -o -name frameset.json)" ]
check "/etc/facet/facet.conf reads the examples' frame set" \
	grep -q '^device = /usr/share/doc/facet/examples/frames ' "$D/etc/facet/facet.conf"
# The installed example, with its frame set where the installed system has it.
sed "s|^device = /usr/share|device = $D/usr/share|" "$D/etc/facet/facet.conf" >"$T/facet.conf"
out=$("$B/facetd" --check-config -c "$T/facet.conf" 2>&1)
check "installed facet.conf passes --check-config ($out)" [ "$out" = "configuration OK" ]
"$B/facet" fit -i "$D/usr/share/doc/facet/examples/frames" -o "$T/fitted" --quiet 2>/dev/null
check "the installed demo frame set fits" [ -s "$T/fitted/report.json" ]
# Modules (Aravis, libcamera, OpenCV): installed under PREFIX/lib/facet, not
# linked into the binaries, found by the installed facet beside itself.
for m in "$B"/lib/facet/*.so; do
	[ -e "$m" ] || continue
	check "installed /usr/lib/facet/$(basename "$m")" [ -s "$D/usr/lib/facet/$(basename "$m")" ]
done
for b in usr/bin/facet usr/sbin/facetd; do
	libs=$(readelf -d "$D/$b" | grep -E 'NEEDED.*(aravis|camera|opencv)')
	check "/$b does not link Aravis, libcamera or OpenCV ($libs)" [ -z "$libs" ]
done
png=$(ls "$D"/usr/share/doc/facet/examples/frames/*.png | head -n 1)
if [ -e "$D/usr/lib/facet/facet-opencv.so" ]; then
	out=$(env -u FACET_MODULE_DIR "$D/usr/bin/facet" calibrate camera --board 9x6 --square 10 "$png" 2>&1)
	check "the installed facet loads its OpenCV module ($out)" grep -q "not found in: .*$(basename "$png")" <<<"$out"
	mv "$D/usr/lib/facet/facet-opencv.so" "$T/"
	out=$(env -u FACET_MODULE_DIR "$D/usr/bin/facet" calibrate camera --board 9x6 --square 10 "$png" 2>&1)
	check "  a missing module is one line naming it ($out)" \
		[ "$(wc -l <<<"$out")" -eq 1 -a -n "$(grep -F "chessboard detection (OpenCV): cannot load $D/usr/lib/facet/facet-opencv.so: No such file or directory" <<<"$out")" ]
	mv "$T/facet-opencv.so" "$D/usr/lib/facet/"
fi
for ex in "$D"/usr/share/doc/facet/examples/*.conf; do
	out=$("$B/facet" config --check -c "$ex" 2>&1)
	check "example $(basename "$ex"): $out" [ "$out" = "configuration OK" ]
done

make -C "$top" -s uninstall BUILD="$build" DESTDIR="$D" PREFIX=/usr >"$T/uninstall.log" 2>&1; rc=$?
left=$(cd "$D" 2>/dev/null && find . -mindepth 1 | head -n 5)
check "make uninstall DESTDIR leaves nothing (rc $rc${left:+, left: $left})" [ $rc -eq 0 -a -z "$left" ]
make -C "$top" -s install BUILD="$build" DESTDIR="$D" PREFIX=/usr >/dev/null 2>&1
echo "# my bench" >>"$D/etc/facet/facet.conf"
make -C "$top" -s uninstall BUILD="$build" DESTDIR="$D" PREFIX=/usr >"$T/uninstall.log" 2>&1
left=$(cd "$D" && find . -type f)
check "an edited /etc/facet/facet.conf stays, nothing else ($left)" [ "$left" = "./etc/facet/facet.conf" ]
check "  and uninstall says so" grep -q "was edited; left as it is" "$T/uninstall.log"

if ! command -v man >/dev/null; then
	echo "SKIP: man not installed (man-db): pages not rendered"
	finish; exit
fi
for page in "$top"/docs/man/*.[158]; do
	name=$(basename "$page")
	MANWIDTH=80 man -l "$page" >"$T/page.txt" 2>"$T/page.err"; rc=$?
	check "man -l $name renders without warnings (rc $rc)" [ $rc -eq 0 -a ! -s "$T/page.err" -a -s "$T/page.txt" ]
	check "  has an EXAMPLES section" grep -q '^EXAMPLES$' "$T/page.txt"
	check "  no literal backticks" [ "$(grep -c '`' "$T/page.txt")" -eq 0 ]
	check "  names no file of the source tree (docs/...)" [ -z "$(grep -E '(^|[^/])docs/[a-z]' "$T/page.txt")" ]
done
MANWIDTH=80 man -l "$top/docs/man/facet.1" >"$T/page.txt" 2>/dev/null
for c in eval render fit record measure status abort lights reload calibrate config; do
	check "facet(1) describes 'facet $c'" grep -qE "^ {7}(calibrate )?$c( |$)" "$T/page.txt"
done
check "facet(1) documents the exit statuses 0 to 5" [ "$(sed -n '/^EXIT STATUS/,/^FILES/p' "$T/page.txt" | grep -cE '^ {7}[0-5] ')" -eq 6 ]
finish
