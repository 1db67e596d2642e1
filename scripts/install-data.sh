#!/bin/sh
# Installs facet's data files; called by `make install` as
#   scripts/install-data.sh "$DESTDIR" "$PREFIX"
# and removes exactly those by `make uninstall` as
#   scripts/install-data.sh --uninstall "$DESTDIR" "$PREFIX"
#
#   PREFIX/lib/systemd/system/facetd.{service,socket}  (binary path filled in)
#   PREFIX/lib/sysusers.d/facet.conf, PREFIX/lib/tmpfiles.d/facet.conf
#   PREFIX/lib/udev/rules.d/60-facet-gpio.rules         /dev/gpiochip* for group gpio
#   PREFIX/share/man/man{1,5,8}/                        facet(1), facet.conf(5), facetd(8)
#   PREFIX/share/doc/facet/                             README, protocol, bench setup, ...
#   PREFIX/share/doc/facet/examples/                    replay.conf + its frame set,
#                                                       v4l2-webcam.conf, gige-16.conf
#   /etc/facet/facet.conf                               the replay example, its frame set
#                                                       named by absolute path; never
#                                                       overwritten, removed by uninstall
#                                                       only while unchanged
set -eu
mode=install
if [ "${1-}" = "--uninstall" ]; then
	mode=uninstall
	shift
fi
destdir=${1-}
prefix=${2:-/usr/local}
top=$(cd "$(dirname "$0")/.." && pwd)

unitdir="$destdir$prefix/lib/systemd/system"
sysusersdir="$destdir$prefix/lib/sysusers.d"
tmpfilesdir="$destdir$prefix/lib/tmpfiles.d"
udevdir="$destdir$prefix/lib/udev/rules.d"
mandir="$destdir$prefix/share/man"
docdir="$destdir$prefix/share/doc/facet"
webdir="$destdir$prefix/share/facet/web"
exdir_final="$prefix/share/doc/facet/examples"   # as the installed system sees it
confdir="$destdir/etc/facet"
docs="README.md docs/bench-setup.md docs/protocol.md docs/config.md docs/formats.md
docs/calibration.md docs/daemon.md docs/physics.md docs/fit.md docs/acquisition.md
docs/http.md docs/fleet.md docs/contract.md docs/architecture.md docs/bench-test.md"

# The /etc/facet/facet.conf this installation writes: the replay example
# reading the frame set from the examples directory.
etc_conf() {
	sed "s|^device = frames .*|device = $exdir_final/frames   # the demo frame set; see $exdir_final|" \
		"$top/config/examples/replay.conf"
}

do_install() {
	install -d "$unitdir" "$sysusersdir" "$tmpfilesdir"
	for u in facetd.service facetd.socket; do
		sed "s|@SBINDIR@|$prefix/sbin|g" "$top/systemd/$u" >"$unitdir/$u.tmp"
		chmod 0644 "$unitdir/$u.tmp"
		mv "$unitdir/$u.tmp" "$unitdir/$u"
	done
	install -m 0644 "$top/systemd/facet.sysusers" "$sysusersdir/facet.conf"
	install -m 0644 "$top/systemd/facet.tmpfiles" "$tmpfilesdir/facet.conf"
	install -d "$udevdir"
	install -m 0644 "$top/systemd/60-facet-gpio.rules" "$udevdir/60-facet-gpio.rules"

	install -d "$docdir/examples"
	for f in $docs; do
		[ -f "$top/$f" ] && install -m 0644 "$top/$f" "$docdir/$(basename "$f")"
	done
	for f in "$top"/config/examples/*.conf; do
		install -m 0644 "$f" "$docdir/examples/"
	done
	for d in "$top"/config/examples/*/; do
		[ -f "$d/frameset.json" ] || continue
		name=$(basename "$d")
		rm -rf "$docdir/examples/$name"
		cp -R "$d" "$docdir/examples/$name"
		chmod -R u=rwX,go=rX "$docdir/examples/$name"
	done

	install -d "$confdir"
	if [ -e "$confdir/facet.conf" ]; then
		echo "install-data: $confdir/facet.conf exists; left as it is"
	else
		etc_conf >"$confdir/facet.conf.tmp"
		chmod 0644 "$confdir/facet.conf.tmp"
		mv "$confdir/facet.conf.tmp" "$confdir/facet.conf"
	fi

	# The web page facetd serves ([http] web_dir defaults to this directory).
	install -d "$webdir"
	install -m 0644 "$top"/web/*.html "$top"/web/*.css "$top"/web/*.js "$webdir/"

	for page in "$top"/docs/man/*.[158]; do
		[ -f "$page" ] || continue
		section=${page##*.}
		install -d "$mandir/man$section"
		install -m 0644 "$page" "$mandir/man$section/$(basename "$page")"
	done
}

# With a DESTDIR: rmdir DIR and its parents while empty, up to DESTDIR
# (a staged tree is left empty). Without one, shared directories such as
# /usr/local/share/man/man1 stay.
prune() {
	d=$1
	[ -n "$destdir" ] || return 0
	while [ -d "$d" ] && [ "$d" != "$destdir" ] && [ "$d" != "/" ]; do
		rmdir "$d" 2>/dev/null || return 0
		d=$(dirname "$d")
	done
}

do_uninstall() {
	rm -f "$unitdir/facetd.service" "$unitdir/facetd.socket" \
	      "$sysusersdir/facet.conf" "$tmpfilesdir/facet.conf" "$udevdir/60-facet-gpio.rules"
	for page in "$top"/docs/man/*.[158]; do
		rm -f "$mandir/man${page##*.}/$(basename "$page")"
		prune "$mandir/man${page##*.}"
	done
	rm -rf "$docdir" "$webdir"
	prune "$destdir$prefix/share/facet"
	if [ -f "$confdir/facet.conf" ]; then
		if etc_conf | cmp -s - "$confdir/facet.conf"; then
			rm -f "$confdir/facet.conf"
		else
			echo "install-data: $confdir/facet.conf was edited; left as it is"
		fi
	fi
	rmdir "$confdir" 2>/dev/null || true
	for d in "$unitdir" "$sysusersdir" "$tmpfilesdir" "$udevdir" "$destdir$prefix/share/doc" "$destdir/etc"; do
		prune "$d"
	done
}

"do_$mode"
