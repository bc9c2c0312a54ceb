#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Runs a capture test program against the real vivid driver: Debian's kernel under QEMU (TCG).
#
#   run-vm-tests.sh TEST_PROGRAM CACHE_DIR [vivid|libcamera] [PROGRAM...]
#
# TEST_PROGRAM is a statically linked binary (vm_capture) that runs in a bare initramfs with
# vivid loaded; each further PROGRAM (the rigcal program, for the daemon test) is packed at
# /NAME with the shared libraries ldd finds for it, at their own paths. With "libcamera" it is instead a normal (dynamic) binary run in a chroot of this
# machine's root, shared read-only over virtio-9p, with vimc loaded and systemd-udevd running
# (libcamera only sees devices udev has processed); Debian's kernel has no vimc, so it is built
# here from linux-source-6.1 (fetched with apt, the kernel's own version) against the installed
# linux-headers. CACHE_DIR keeps the downloads between runs. Exits 0 when the program passed
# inside the VM, 1 when it failed or the VM did not report, 77 (ctest's SKIP) when a tool, a
# package or the kernel is unavailable: a machine that cannot run the test must never report it
# passed.
set -euo pipefail

prog=${1:?usage: run-vm-tests.sh TEST_PROGRAM CACHE_DIR}
cache=${2:?usage: run-vm-tests.sh TEST_PROGRAM CACHE_DIR}
mode=${3:-vivid}
shift $(( $# < 3 ? $# : 3 ))
extras=("$@")
skip() { echo "SKIP: $*" >&2; exit 77; }

for tool in qemu-system-x86_64 cpio depmod modprobe apt-cache apt-get dpkg-deb gzip; do
    command -v "$tool" >/dev/null || skip "$tool not found (packages: qemu-system-x86 cpio kmod)"
done
busybox=$(command -v busybox || true)
[ -n "$busybox" ] || skip "busybox not found (package busybox-static)"
# A dynamic busybox would need its libraries in the initramfs; only the static one will do.
if ldd "$busybox" >/dev/null 2>&1; then skip "$busybox is not static (package busybox-static)"; fi
[ -x "$prog" ] || { echo "FAIL: $prog is not executable" >&2; exit 1; }
prog=$(realpath "$prog")
if [ "$mode" = libcamera ]; then
    for tool in udevadm make tar xz; do
        command -v "$tool" >/dev/null || skip "$tool not found (packages: udev make tar xz-utils)"
    done
    ls /usr/lib/*/libcamera/ipa_vimc.so >/dev/null 2>&1 ||
        skip "libcamera's vimc IPA module is missing (package libcamera-ipa)"
fi

# The kernel ABI changes with security updates: resolve it now, not when this was written.
pkg=$(apt-cache depends linux-image-amd64 2>/dev/null |
      awk '/Depends: linux-image-[0-9]/ { print $2; exit }')
[ -n "$pkg" ] || skip "apt-cache cannot resolve linux-image-amd64"
kver=${pkg#linux-image-}
mkdir -p "$cache"
cache=$(cd "$cache" && pwd) # absolute: kbuild runs in the headers folder
kroot="$cache/$pkg"
if [ ! -f "$kroot/boot/vmlinuz-$kver" ]; then
    ( cd "$cache" && apt-get download "$pkg" >/dev/null 2>&1 ) || skip "apt-get download $pkg failed"
    rm -rf "$kroot.tmp"
    dpkg-deb -x "$cache/${pkg}"_*.deb "$kroot.tmp"
    rm -f "$cache/${pkg}"_*.deb
    rm -rf "$kroot" && mv "$kroot.tmp" "$kroot"
fi
depmod -b "$kroot" "$kver"

# vimc, built out of tree from the kernel's own source against its installed headers.
if [ "$mode" = libcamera ]; then
    [ -d "/usr/src/linux-headers-$kver" ] ||
        skip "no /usr/src/linux-headers-$kver (package linux-headers-amd64 of the same ABI)"
    vimc="$cache/vimc-$kver/vimc.ko"
    if [ ! -f "$vimc" ]; then
        ver=$(apt-cache show "$pkg" 2>/dev/null | awk '/^Version:/ { print $2; exit }')
        [ -n "$ver" ] || skip "apt-cache cannot tell the version of $pkg"
        series=linux-source-$(echo "$kver" | cut -d. -f1,2) # linux-source-6.1
        src="$cache/$series-$ver"
        if [ ! -d "$src/vimc" ]; then
            ( cd "$cache" && apt-get download "$series=$ver" >/dev/null 2>&1 ) ||
                skip "apt-get download $series=$ver failed"
            rm -rf "$src" && mkdir -p "$src"
            dpkg-deb --fsys-tarfile "$cache/${series}_"*.deb |
                tar -xO --wildcards "*/$series.tar.xz" |
                xz -dc | tar -x -C "$src" --strip-components=4 \
                    "$series/drivers/media/test-drivers/vimc"
            rm -f "$cache/${series}_"*.deb
        fi
        rm -rf "$cache/vimc-$kver" && cp -r "$src/vimc" "$cache/vimc-$kver"
        make -s -C "/usr/src/linux-headers-$kver" M="$cache/vimc-$kver" CONFIG_VIDEO_VIMC=m \
            modules >/dev/null 2>&1 || { echo "FAIL: building vimc against $kver" >&2; exit 1; }
    fi
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
root="$work/root"
mkdir -p "$root/bin" "$root/mod" "$root/proc" "$root/sys" "$root/dev" "$root/tmp"
cp "$busybox" "$root/bin/busybox"
[ "$mode" = libcamera ] || cp "$prog" "$root/test"
for extra in ${extras[@]+"${extras[@]}"}; do
    [ -x "$extra" ] || { echo "FAIL: $extra is not executable" >&2; exit 1; }
    # Without its debug sections (the rigcal program: 121 MB with them, 40 MB more initramfs).
    strip --strip-debug -o "$root/$(basename "$extra")" "$extra" 2>/dev/null ||
        cp "$extra" "$root/$(basename "$extra")"
    # "libX.so => /path (addr)" and the loader's "/lib64/ld-linux-x86-64.so.2 (addr)".
    libs=$( (ldd "$extra" || true) | awk '$2 == "=>" && $3 ~ /^\// { print $3 } $1 ~ /^\// { print $1 }')
    for lib in $libs; do
        mkdir -p "$root$(dirname "$lib")"
        cp -L "$lib" "$root$lib"
    done
done

# The modules in load order, as modprobe resolves their dependencies (mc, videodev, ...).
modules=()
add_module() { # PATH
    local name
    name=$(basename "$1")
    case "$name" in
        *.ko.xz) name=${name%.xz}; xz -dc "$1" > "$root/mod/$name" ;;
        *.ko.zst) name=${name%.zst}; zstd -qdc "$1" > "$root/mod/$name" ;;
        *) cp "$1" "$root/mod/$name" ;;
    esac
    case " ${modules[*]} " in *" $name "*) ;; *) modules+=("$name") ;; esac
}
if [ "$mode" = libcamera ]; then
    wanted="virtio_pci 9pnet_virtio 9p $(modinfo -F depends "$vimc" | tr , ' ')"
else
    wanted=vivid
fi
for m in $wanted; do
    while read -r path; do add_module "$path"; done < <(
        modprobe -d "$kroot" -S "$kver" --show-depends "$m" | awk '/^insmod/ { print $2 }')
done
[ "$mode" = libcamera ] && add_module "$vimc"
[ ${#modules[@]} -gt 1 ] || { echo "FAIL: modprobe found no $wanted in $kroot" >&2; exit 1; }

if [ "$mode" = libcamera ]; then
    # The host's root, read-only, with this VM's /dev, /proc, /sys and a fresh /run; udevd
    # processes the vimc devices before the test looks for cameras.
    run_test="mkdir -p /host
mount -t 9p -o trans=virtio,version=9p2000.L,ro host /host || echo 'mount 9p failed'
mount --bind /dev /host/dev
mount --bind /proc /host/proc
mount --bind /sys /host/sys
mount -t tmpfs run /host/run
chroot /host /bin/sh -c 'export SYSTEMD_IGNORE_CHROOT=1
/lib/systemd/systemd-udevd --daemon
udevadm trigger --action=add
udevadm settle
exec $prog'"
    qemu_extra=(-fsdev local,id=host,path=/,security_model=none,readonly=on,multidevs=remap
                -device virtio-9p-pci,fsdev=host,mount_tag=host)
    what="vimc and libcamera"
else
    run_test=/test
    qemu_extra=()
    what="vivid n_devs=2 (capture + output each)"
fi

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
$run_test
echo "RIGCAL-VM-EXIT \$?"
poweroff -f
INIT
chmod +x "$root/init"
( cd "$root" && find . | cpio -o -H newc --quiet | gzip -1 ) > "$work/initrd.gz"

log="$work/console.log"
echo "booting $pkg with $what" >&2
status=0
timeout 600 qemu-system-x86_64 -accel tcg,thread=multi -cpu max -m 1024 -smp 2 \
    -display none -nodefaults -serial stdio -no-reboot \
    -kernel "$kroot/boot/vmlinuz-$kver" -initrd "$work/initrd.gz" \
    -append "console=ttyS0 panic=-1 rdinit=/init quiet" "${qemu_extra[@]}" \
    < /dev/null > "$log" 2>&1 || status=$?
tr -d '\r' < "$log" > "$log.txt"
[ -z "${RIGCAL_VM_LOG:-}" ] || cp "$log.txt" "$RIGCAL_VM_LOG" # the whole console, to debug
grep -v '^\[' "$log.txt" | grep -E 'FAIL|vivid:|single stream|stereo:|record:|loopback:|daemon:|libcamera|RIGCAL-VM|insmod|mount' >&2 || true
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
