#!/bin/sh
# Installs facet's data files; called by `make install` as
#   scripts/install-data.sh "$DESTDIR" "$PREFIX"
# systemd units (with the binary path filled in), sysusers.d/tmpfiles.d
# snippets, an example /etc/facet/facet.conf (never overwriting one that
# exists) and the man pages.
set -eu
destdir=${1-}
prefix=${2:-/usr/local}
top=$(cd "$(dirname "$0")/.." && pwd)

unitdir="$destdir$prefix/lib/systemd/system"
sysusersdir="$destdir$prefix/lib/sysusers.d"
tmpfilesdir="$destdir$prefix/lib/tmpfiles.d"
mandir="$destdir$prefix/share/man"
confdir="$destdir/etc/facet"

install -d "$unitdir" "$sysusersdir" "$tmpfilesdir"
for u in facetd.service facetd.socket; do
	sed "s|@SBINDIR@|$prefix/sbin|g" "$top/systemd/$u" >"$unitdir/$u.tmp"
	chmod 0644 "$unitdir/$u.tmp"
	mv "$unitdir/$u.tmp" "$unitdir/$u"
done
install -m 0644 "$top/systemd/facet.sysusers" "$sysusersdir/facet.conf"
install -m 0644 "$top/systemd/facet.tmpfiles" "$tmpfilesdir/facet.conf"

if [ -f "$top/config/examples/replay.conf" ]; then
	install -d "$confdir"
	if [ -e "$confdir/facet.conf" ]; then
		echo "install-data: $confdir/facet.conf exists; left as it is"
	else
		install -m 0644 "$top/config/examples/replay.conf" "$confdir/facet.conf"
	fi
	# The replay example refers to a frame set beside it.
	for d in "$top"/config/examples/*/; do
		[ -f "$d/frameset.json" ] || continue
		name=$(basename "$d")
		[ -e "$confdir/$name" ] || cp -R "$d" "$confdir/$name"
	done
fi

# The web page facetd serves ([http] web_dir defaults to this directory).
install -d "$destdir$prefix/share/facet/web"
install -m 0644 "$top"/web/*.html "$top"/web/*.css "$top"/web/*.js "$destdir$prefix/share/facet/web/"

for page in "$top"/docs/man/*.[158]; do
	[ -f "$page" ] || continue
	section=${page##*.}
	install -d "$mandir/man$section"
	install -m 0644 "$page" "$mandir/man$section/$(basename "$page")"
done
