#!/bin/bash
# systemd integration files: scripts/install-data.sh installs the
# units, sysusers/tmpfiles snippets, example config and man pages into a
# DESTDIR; `systemd-analyze verify` on the installed units must print
# nothing and `systemd-analyze security --offline=yes` must rate
# facetd.service at an exposure of 2.5 or less.
set -u
top=$(cd "$(dirname "$0")/.." && pwd)
B=${FACET_BUILD:-$top/build}
pass=0 fail=0
ok() { pass=$((pass + 1)); echo "ok   $*"; }
bad() { fail=$((fail + 1)); echo "FAIL $*"; }
check() { local d=$1; shift; if "$@"; then ok "$d"; else bad "$d"; fi; }

T=$(mktemp -d)
trap 'rm -rf "$T"' EXIT
# PREFIX inside the temporary directory, so ExecStart= names a binary that
# exists there; DESTDIR receives /etc.
P=$T/prefix
D=$T/dest
"$top/scripts/install-data.sh" "$D" "$P" >"$T/install.log" 2>&1; rc=$?
check "install-data.sh succeeds" [ $rc -eq 0 ]
U=$D$P/lib/systemd/system
for f in "$U/facetd.service" "$U/facetd.socket" "$D$P/lib/sysusers.d/facet.conf" "$D$P/lib/tmpfiles.d/facet.conf"; do
	check "installed ${f#$D$P/}" [ -s "$f" ]
done
check "ExecStart= points at PREFIX/sbin/facetd" grep -q "^ExecStart=$P/sbin/facetd " "$U/facetd.service"
check "ExecStartPre= runs --check-config" grep -q "^ExecStartPre=$P/sbin/facetd --check-config" "$U/facetd.service"
check "no @placeholders left" [ -z "$(grep -l '@[A-Z]*@' "$U"/* 2>/dev/null)" ]
if [ -d "$top/config/examples" ]; then
	check "example /etc/facet/facet.conf installed" [ -s "$D/etc/facet/facet.conf" ]
	if [ -x "$B/facetd" ]; then
		out=$("$B/facetd" --check-config -c "$D/etc/facet/facet.conf" 2>&1)
		check "installed example passes facetd --check-config ($out)" [ "$out" = "configuration OK" ]
	fi
	echo "# local edit" >>"$D/etc/facet/facet.conf"
	"$top/scripts/install-data.sh" "$D" "$P" >/dev/null 2>&1
	check "reinstall keeps an edited /etc/facet/facet.conf" grep -q "^# local edit" "$D/etc/facet/facet.conf"
fi
for f in index.html app.js app.css; do
	check "web page file $f installed" cmp -s "$top/web/$f" "$D$P/share/facet/web/$f"
done
for page in "$top"/docs/man/*.[158]; do
	[ -f "$page" ] || continue
	s=${page##*.}
	check "man page $(basename "$page") installed" [ -s "$D$P/share/man/man$s/$(basename "$page")" ]
	if command -v man >/dev/null; then
		w=$(MANWIDTH=80 man -l "$page" 2>&1 >/dev/null | grep -v '^$')
		check "  $(basename "$page") renders without warnings" [ -z "$w" ]
	fi
done

if ! command -v systemd-analyze >/dev/null; then
	echo "SKIP: systemd-analyze not available: unit checks not run"
	echo "$pass passed, $fail failed, 1 skipped"
	[ $fail -eq 0 ]; exit
fi
install -D -m 0755 "${B}/facetd" "$P/sbin/facetd" 2>/dev/null || {
	# The units only need an executable there to verify.
	install -d "$P/sbin"; printf '#!/bin/sh\n' >"$P/sbin/facetd"; chmod 0755 "$P/sbin/facetd"; }
out=$(systemd-analyze verify --man=no "$U/facetd.service" "$U/facetd.socket" 2>&1); rc=$?
check "systemd-analyze verify prints nothing (rc $rc)" [ $rc -eq 0 -a -z "$out" ]
[ -n "$out" ] && echo "$out"
sec=$(systemd-analyze security --offline=yes --no-pager "$U/facetd.service" 2>&1)
level=$(echo "$sec" | sed -nE 's/.*Overall exposure level for facetd.service: ([0-9.]+).*/\1/p')
echo "     exposure: ${level:-?}"
check "systemd-analyze security --offline=yes: exposure ${level:-?} <= 2.5" \
	awk -v l="${level:-99}" 'BEGIN { exit !(l <= 2.5) }'
# The rating discriminates: the same unit without its hardening fails it.
grep -vE '^(Protect|Private|Restrict|SystemCall|Capability|NoNew|Device|Memory|Lock|IPAddress|UMask|ProcSubset|Keyring|RemoveIPC)' \
	"$U/facetd.service" >"$T/weak.service"
wl=$(systemd-analyze security --offline=yes --no-pager "$T/weak.service" 2>&1 |
	sed -nE 's/.*Overall exposure level for weak.service: ([0-9.]+).*/\1/p')
check "  an unhardened copy rates ${wl:-?} > 2.5" awk -v l="${wl:-0}" 'BEGIN { exit !(l > 2.5) }'
# The hardening the issue names, present and not weakened by a later line.
for kv in Type=notify NoNewPrivileges=yes CapabilityBoundingSet= ProtectSystem=strict \
	"SystemCallFilter=@system-service" "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK" \
	"DeviceAllow=char-video4linux rw" "DeviceAllow=char-gpiochip rw" StateDirectory=facet \
	RuntimeDirectory=facet User=facet PrivateTmp=yes ProtectHome=yes MemoryDenyWriteExecute=yes; do
	check "unit has $kv" grep -qxF "$kv" "$U/facetd.service"
done
check "socket unit listens on /run/facet/facetd.sock" grep -qx "ListenStream=/run/facet/facetd.sock" "$U/facetd.socket"
if command -v systemd-sysusers >/dev/null; then
	out=$(systemd-sysusers --dry-run --root="$T/sysroot" "$D$P/lib/sysusers.d/facet.conf" 2>&1); rc=$?
	check "systemd-sysusers accepts the snippet (rc $rc)" [ $rc -eq 0 ]
fi
echo "$pass passed, $fail failed"
[ $fail -eq 0 ]
