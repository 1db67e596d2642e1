#!/bin/sh
# Installs the Debian 12 packages facet builds and tests with, only those
# missing. Uses sudo when not root.
set -eu
PKGS="build-essential g++ pkg-config make
libpng-dev libdeflate-dev libtiff-dev libjansson-dev libinih-dev libsystemd-dev libcmocka-dev libssl-dev libmd-dev libusb-1.0-0-dev
libcairo2-dev fonts-dejavu-core man-db
libgpiod-dev gpiod libaravis-dev aravis-tools libcamera-dev
libopencv-core-dev libopencv-imgproc-dev libopencv-calib3d-dev
python3 python3-numpy valgrind systemd strace
clang libclang-rt-14-dev
libsqlite3-dev sqlite3 libmosquitto-dev mosquitto mosquitto-clients python3-tifffile
libmicrohttpd-dev libturbojpeg0-dev curl chromium chromium-driver python3-selenium"
missing=""
for p in $PKGS; do
	dpkg-query -W -f='${Status}\n' "$p" 2>/dev/null | grep -q '^install ok installed$' || missing="$missing $p"
done
[ -z "$missing" ] && exit 0
echo "install-deps: installing:$missing"
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO=sudo
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# shellcheck disable=SC2086
$SUDO apt-get install -y -qq --no-install-recommends $missing
