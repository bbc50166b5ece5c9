#!/usr/bin/env bash
# Runs one program inside a throw-away Linux VM whose kernel has SocketCAN and vcan, with can-utils
# (candump, cansend, cangen) as real peers. The build and CI machines' kernel has no AF_CAN.
#
# Usage: tests/vm/run-in-vm.sh PROGRAM [ARGS...]
#   PROGRAM is copied into the VM with the shared libraries ldd reports and run as root, in /extra,
#   with vcan0 and vcan1 up. Its exit status is this script's exit status.
#   VM_EXTRA="f1 f2"  copies more files into /extra.
#   VM_TIMEOUT=S      kills the VM after S seconds (default 300): exit 124.
#   VM_CACHE=DIR      where the kernel is unpacked once (default ~/.cache/minibus-vm).
# Exit 125: the VM could not be prepared or did not report a status (its console is shown).
# Needs: qemu-system-x86 busybox-static can-utils cpio (installed by .ci/setup) and a Debian
# kernel package, fetched here once with `apt-get download` (not installed).
# Timings inside the VM mean nothing (software emulation, TCG): behaviour only.
set -euo pipefail
die() { echo "run-in-vm: $*" >&2; exit 125; }
[ $# -ge 1 ] || die "usage: run-in-vm.sh PROGRAM [ARGS...]"
prog=$(readlink -f "$1") || die "no such program: $1"; shift
[ -x "$prog" ] || die "not an executable: $prog"
extra=()
for f in ${VM_EXTRA:-}; do extra+=("$(readlink -f "$f")"); done

for t in qemu-system-x86_64 candump cansend cpio gzip; do
  command -v "$t" >/dev/null || die "'$t' is missing: run .ci/setup (qemu-system-x86 busybox-static can-utils cpio)"
done
busybox=$(command -v busybox || true)
[ -n "$busybox" ] || die "busybox is missing: run .ci/setup (busybox-static)"
ldd "$busybox" >/dev/null 2>&1 && die "$busybox is dynamically linked: install busybox-static"

cache=${VM_CACHE:-$HOME/.cache/minibus-vm}
mkdir -p "$cache"
if ! ls "$cache"/kernel/boot/vmlinuz-* >/dev/null 2>&1; then
  pkg=$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/.*Depends: \(linux-image-[0-9].*\)/\1/p' | head -n1)
  [ -n "$pkg" ] || die "cannot find the Debian kernel package (run apt-get update)"
  tmp=$(mktemp -d "$cache/dl.XXXXXX")
  (cd "$tmp" && apt-get download "$pkg" >/dev/null 2>&1) || die "apt-get download $pkg failed"
  dpkg -x "$tmp"/linux-image-*.deb "$tmp/kernel" || die "cannot unpack $pkg"
  rm -rf "$cache/kernel" && mv "$tmp/kernel" "$cache/kernel" && rm -rf "$tmp"
fi
vmlinuz=$(ls "$cache"/kernel/boot/vmlinuz-* | head -n1)
mods=$(ls -d "$cache"/kernel/lib/modules/*/kernel | head -n1)

root=$(mktemp -d)
log=$(mktemp)
trap 'rm -rf "$root" "$log"' EXIT
mkdir -p "$root"/{bin,dev,proc,sys,tmp,lib/modules,extra}
cp "$busybox" "$root/bin/busybox"
for m in net/can/can.ko net/can/can-raw.ko net/can/can-bcm.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
  f=$(ls "$mods"/$m* 2>/dev/null | head -n1) || true
  [ -n "$f" ] || die "kernel module $m not found in $mods"
  name=$(basename "$m")
  case "$f" in
    *.xz) xz -dc "$f" >"$root/lib/modules/$name" ;;
    *.zst) zstd -qdc "$f" >"$root/lib/modules/$name" ;;
    *) cp "$f" "$root/lib/modules/$name" ;;
  esac
done
copy_with_libs() {
  cp "$1" "$root/bin/"
  for l in $(ldd "$1" 2>/dev/null | grep -o '/[^ ]*\.so[^ ]*'); do
    mkdir -p "$root$(dirname "$l")" && cp -L "$l" "$root$l"
  done
}
for t in candump cansend cangen; do copy_with_libs "$(command -v $t)"; done
copy_with_libs "$prog"
for f in "${extra[@]}"; do cp -r "$f" "$root/extra/"; done

args=$(printf '%q ' "$@")
cat >"$root/init" <<INIT
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc; mount -t sysfs sys /sys; mount -t devtmpfs dev /dev; mount -t tmpfs tmp /tmp
for m in can can-raw can-bcm can-dev vcan; do insmod /lib/modules/\$m.ko || echo "VM: insmod \$m failed"; done
for i in vcan0 vcan1; do ip link add dev \$i type vcan && ip link set up \$i; done
ip link set up lo
export PATH=/bin RUST_BACKTRACE=1
cd /extra
/bin/$(basename "$prog") $args
echo "VM_EXIT_STATUS=\$?"
poweroff -f
INIT
chmod +x "$root/init"
(cd "$root" && find . | cpio -o -H newc 2>/dev/null | gzip -1) >"$cache/initrd.$$.gz"

set +e
timeout "${VM_TIMEOUT:-300}" qemu-system-x86_64 -accel tcg -m "${VM_MEM:-1024}" -smp 1 \
  -kernel "$vmlinuz" -initrd "$cache/initrd.$$.gz" -append "console=ttyS0 quiet panic=-1" \
  -nographic -no-reboot -nodefaults -serial stdio </dev/null >"$log" 2>&1
qemu=$?
set -e
rm -f "$cache/initrd.$$.gz"
grep -av 'VM_EXIT_STATUS' "$log" || true
code=$(tr -d '\r' <"$log" | sed -n 's/.*VM_EXIT_STATUS=\([0-9]*\).*/\1/p' | tail -n1)
if [ -z "$code" ]; then
  [ "$qemu" -eq 124 ] && { echo "run-in-vm: the VM timed out after ${VM_TIMEOUT:-300} s" >&2; exit 124; }
  die "the VM did not report an exit status (qemu exit $qemu)"
fi
exit "$code"
