#!/bin/sh
# Installs what `make check-arm64` needs on a Debian 12 x86-64 machine: the
# aarch64 cross compiler, qemu-user, and the arm64 multiarch -dev packages of
# the required libraries and of libgpiod (the GPIO of a Raspberry Pi class
# bench computer; the Aravis, libcamera and OpenCV backends are left out of
# the arm64 build: they need a C++ cross compiler). Does nothing when all
# are installed; uses sudo when not root. Waits for the dpkg lock rather
# than failing on it.
set -eu
PKGS="gcc-aarch64-linux-gnu qemu-user libc6:arm64
libpng-dev:arm64 libdeflate-dev:arm64 libtiff-dev:arm64 libjansson-dev:arm64 libinih-dev:arm64
libsystemd-dev:arm64 libssl-dev:arm64 libmd-dev:arm64 libcmocka-dev:arm64 libgpiod-dev:arm64
libmicrohttpd-dev:arm64 libturbojpeg0-dev:arm64 libcairo2-dev:arm64
libfontconfig-dev:arm64 libsqlite3-dev:arm64 libmosquitto-dev:arm64
file time"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO=sudo
export DEBIAN_FRONTEND=noninteractive
APT_OPTS="-o DPkg::Lock::Timeout=900"
need_update=0
if ! dpkg --print-foreign-architectures | grep -qx arm64; then
	$SUDO dpkg --add-architecture arm64
	need_update=1
fi
# dpkg-query names every installed package of the list: nothing to do when
# all of them are there.
# shellcheck disable=SC2086
n_ok=$(dpkg-query -W -f='${Status}\n' $PKGS 2>/dev/null | grep -c '^install ok installed$')
[ "$n_ok" -eq "$(echo $PKGS | wc -w)" ] && exit 0
echo "install-deps-arm64: installing (apt skips what is there): $(echo $PKGS)"
# The arm64 package lists are fetched only once arm64 is a foreign architecture.
if [ "$need_update" -eq 1 ] || ! ls /var/lib/apt/lists/*binary-arm64_Packages* >/dev/null 2>&1; then
	$SUDO apt-get $APT_OPTS update -qq
fi
# shellcheck disable=SC2086
$SUDO apt-get $APT_OPTS install -y -qq --no-install-recommends $PKGS
