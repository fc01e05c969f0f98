#!/usr/bin/env bash
# Install the Debian packages scripts/vcan-qemu needs to boot a guest with SocketCAN vcan0:
#   qemu-system-x86   qemu-system-x86_64 (software emulation, TCG)
#   linux-image-amd64 a kernel (/boot/vmlinuz-*) with the can, can-raw and vcan modules
#   busybox-static    the guest's init, insmod, ip, mount, chroot (static: no libraries needed)
# Idempotent: does nothing (and needs no network) when all three are already installed.
# Must run as root on Debian/Ubuntu. Quiet unless something fails (.ci/debian-packages.sh).
set -euo pipefail
exec bash "$(dirname "$0")/debian-packages.sh" vcan-packages \
  qemu-system-x86 linux-image-amd64 busybox-static
