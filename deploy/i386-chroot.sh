#!/usr/bin/env bash
# A 32-bit x86 Debian (the Atom Z5xx's instruction set) in a chroot on an x86-64 host,
# with holofc installed in it: the procedure of deploy/README.md, "A 32-bit Atom board".
#
#   sudo deploy/i386-chroot.sh /work/i386-chroot        # build (idempotent steps)
#   sudo deploy/i386-chroot.sh /work/i386-chroot test   # then: the test suite, the demo
#
# Debian's own i386 packages give Python 3.11, numpy, scipy, matplotlib, pyserial, gcc
# and valgrind; PyPI gives zenoh (its i686 wheel) and the pure-Python rest, downloaded
# on the host with `pip download --platform` (the board may have no network at all).
set -euo pipefail
C=${1:?usage: i386-chroot.sh DIR [test]}
SRC=$(cd "$(dirname "$0")/.." && pwd)
run() { setarch i686 chroot "$C" /usr/bin/env -i HOME=/root LANG=C.UTF-8 \
        PATH=/root/venv/bin:/usr/sbin:/usr/bin:/sbin:/bin "$@"; }
if [ ! -x "$C/usr/bin/python3" ]; then
    debootstrap --arch=i386 --variant=minbase \
        --include=python3,python3-venv,python3-pip,python3-dev,python3-numpy,python3-scipy,gcc,libc6-dev,valgrind,make,git \
        bookworm "$C" http://deb.debian.org/debian
fi
# debootstrap's minbase writes no /etc/hosts (an installed system has one): without it
# "localhost" does not resolve, and the Zenoh TLS tests connect to it by that name (the
# certificates' subjectAltName)
[ -e "$C/etc/hosts" ] || printf '127.0.0.1\tlocalhost\n::1\t\tlocalhost ip6-localhost\n' > "$C/etc/hosts"
for m in proc sys dev dev/pts; do
    mountpoint -q "$C/$m" && continue
    case $m in proc) mount -t proc proc "$C/proc" ;; sys) mount -t sysfs sys "$C/sys" ;;
               *) mount --bind "/$m" "$C/$m" ;; esac
done
run apt-get install -y -q python3-matplotlib python3-serial python3-lz4 python3-zstandard \
    ca-certificates >/dev/null
mkdir -p "$C/root/wheels"
pip download --no-deps --only-binary=:all: --python-version 3.11 --implementation cp \
    --platform manylinux2014_i686 --platform manylinux_2_17_i686 --platform any \
    -d "$C/root/wheels" eclipse-zenoh mcap 'setuptools>=77' wheel 'packaging>=24.2' \
    'pytest>=8' pluggy iniconfig pygments 'hypothesis>=6.100' sortedcontainers attrs \
    mcap-ros2-support
[ -x "$C/root/venv/bin/python" ] || run python3 -m venv --system-site-packages /root/venv
run pip install -q --no-index --find-links /root/wheels 'setuptools>=77' wheel 'packaging>=24.2' \
    eclipse-zenoh mcap pytest hypothesis mcap-ros2-support
rm -rf "$C/root/holofc" && mkdir -p "$C/root/holofc"
git -C "$SRC" archive HEAD | tar -x -C "$C/root/holofc"
run sh -c 'cd /root/holofc && pip install -q --no-index --no-deps --no-build-isolation -e .'
run python -c 'import platform, holofc._native, zenoh; print(platform.machine(), platform.architecture()[0], "holofc._native built")'
if [ "${2:-}" = test ]; then
    run sh -c 'cd /root/holofc && python -m pytest -q -p no:cacheprovider'
    run sh -c 'cd /root/holofc && holofc demo --lockstep'
fi
