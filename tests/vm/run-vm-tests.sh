#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Runs a capture test program against the real vivid driver: Debian's kernel under QEMU (TCG).
#
#   run-vm-tests.sh TEST_PROGRAM CACHE_DIR
#
# TEST_PROGRAM is a statically linked binary (vm_capture); CACHE_DIR keeps the downloaded kernel
# between runs. Exits 0 when the program passed inside the VM, 1 when it failed or the VM did
# not report, 77 (ctest's SKIP) when qemu, busybox, kmod, cpio or the kernel are unavailable:
# a machine that cannot run the test must never report it passed.
set -euo pipefail

prog=${1:?usage: run-vm-tests.sh TEST_PROGRAM CACHE_DIR}
cache=${2:?usage: run-vm-tests.sh TEST_PROGRAM CACHE_DIR}
skip() { echo "SKIP: $*" >&2; exit 77; }

for tool in qemu-system-x86_64 cpio depmod modprobe apt-cache apt-get dpkg-deb gzip; do
    command -v "$tool" >/dev/null || skip "$tool not found (packages: qemu-system-x86 cpio kmod)"
done
busybox=$(command -v busybox || true)
[ -n "$busybox" ] || skip "busybox not found (package busybox-static)"
# A dynamic busybox would need its libraries in the initramfs; only the static one will do.
if ldd "$busybox" >/dev/null 2>&1; then skip "$busybox is not static (package busybox-static)"; fi
[ -x "$prog" ] || { echo "FAIL: $prog is not executable" >&2; exit 1; }

# The kernel ABI changes with security updates: resolve it now, not when this was written.
pkg=$(apt-cache depends linux-image-amd64 2>/dev/null |
      awk '/Depends: linux-image-[0-9]/ { print $2; exit }')
[ -n "$pkg" ] || skip "apt-cache cannot resolve linux-image-amd64"
kver=${pkg#linux-image-}
mkdir -p "$cache"
kroot="$cache/$pkg"
if [ ! -f "$kroot/boot/vmlinuz-$kver" ]; then
    ( cd "$cache" && apt-get download "$pkg" >/dev/null 2>&1 ) || skip "apt-get download $pkg failed"
    rm -rf "$kroot.tmp"
    dpkg-deb -x "$cache/${pkg}"_*.deb "$kroot.tmp"
    rm -f "$cache/${pkg}"_*.deb
    rm -rf "$kroot" && mv "$kroot.tmp" "$kroot"
fi
depmod -b "$kroot" "$kver"

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
root="$work/root"
mkdir -p "$root/bin" "$root/mod" "$root/proc" "$root/sys" "$root/dev" "$root/tmp"
cp "$busybox" "$root/bin/busybox"
cp "$prog" "$root/test"

# vivid's dependencies in load order, as modprobe resolves them (mc, videodev, ...).
modules=()
while read -r path; do
    name=$(basename "$path")
    case "$name" in
        *.ko.xz) xz -dc "$path" > "$root/mod/${name%.xz}"; name=${name%.xz} ;;
        *.ko.zst) zstd -qdc "$path" > "$root/mod/${name%.zst}"; name=${name%.zst} ;;
        *) cp "$path" "$root/mod/$name" ;;
    esac
    modules+=("$name")
done < <(modprobe -d "$kroot" -S "$kver" --show-depends vivid | awk '/^insmod/ { print $2 }')
[ ${#modules[@]} -gt 0 ] || { echo "FAIL: modprobe found no vivid in $kroot" >&2; exit 1; }

cat > "$root/init" <<INIT
#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in ${modules[*]}; do
    case \$m in
        vivid.ko) insmod /mod/\$m n_devs=2 node_types=0x101,0x101 ;;
        *) insmod /mod/\$m ;;
    esac || echo "insmod \$m failed"
done
/test
echo "RIGCAL-VM-EXIT \$?"
poweroff -f
INIT
chmod +x "$root/init"
( cd "$root" && find . | cpio -o -H newc --quiet | gzip -1 ) > "$work/initrd.gz"

log="$work/console.log"
echo "booting $pkg with vivid n_devs=2 (capture + output each)" >&2
status=0
timeout 600 qemu-system-x86_64 -accel tcg,thread=multi -cpu max -m 1024 -smp 2 \
    -display none -nodefaults -serial stdio -no-reboot \
    -kernel "$kroot/boot/vmlinuz-$kver" -initrd "$work/initrd.gz" \
    -append "console=ttyS0 panic=-1 rdinit=/init quiet" < /dev/null > "$log" 2>&1 || status=$?
tr -d '\r' < "$log" > "$log.txt"
grep -v '^\[' "$log.txt" | grep -E 'FAIL|vivid:|single stream|stereo:|record:|loopback:|RIGCAL-VM|insmod' >&2 || true
if [ $status -ne 0 ]; then
    echo "FAIL: qemu exited with $status" >&2
    tail -20 "$log.txt" >&2
    exit 1
fi
code=$(awk '/^RIGCAL-VM-EXIT/ { print $2 }' "$log.txt" | tail -1)
if [ -z "$code" ]; then
    echo "FAIL: the VM did not report" >&2
    tail -30 "$log.txt" >&2
    exit 1
fi
exit $(( code == 0 ? 0 : 1 ))
