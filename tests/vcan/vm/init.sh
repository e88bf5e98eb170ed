#!/bin/busybox sh
# /init of the throwaway vcan VM (packed into the initramfs by harness.py).
#
# Loads the modules listed in /modules.order (virtio, 9p, overlay, CAN; order resolved
# from modules.dep on the host), mounts the host's / read-only over 9p with a RAM
# overlay on top (the guest can write anywhere, the host never sees it; host files
# under /tmp stay visible), mounts the per-run results directory read-write at
# /run/ehss-results, chroots into the host's tree and runs the generated
# /run/ehss-results/guest-cmd.sh there. Lines starting "EHSS_VCAN:" are progress
# markers the host times; "EHSS_VCAN_STATUS=N" is the fallback exit status.
/bin/busybox mkdir -p /bin /proc /sys /dev /lower /rw /newroot
/bin/busybox --install -s /bin
export PATH=/bin

say() { echo "EHSS_VCAN: $*"; }
die() {
    say "GUEST-SETUP-FAILED $*"
    echo "EHSS_VCAN_STATUS=70"
    poweroff -f
}

mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
say KERNEL-UP

for m in $(cat /modules.order); do
    insmod "/lib/modules/$m.ko" || die "insmod $m"
done
say MODULES-LOADED

# msize 500 KB, the virtio maximum: fewer 9p round trips (each costs a lot under TCG).
P9OPTS=trans=virtio,version=9p2000.L,msize=512000
mount -t 9p -o "$P9OPTS,ro,cache=loose" host /lower || die "mount 9p host"
mount -t tmpfs -o mode=0755 rw /rw || die "mount tmpfs /rw"
mkdir -p /rw/upper /rw/work
mount -t overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work overlay /newroot \
    || die "mount overlay"

R=/newroot
mount -t proc proc "$R/proc" || die "mount proc"
mount -t sysfs sysfs "$R/sys" || die "mount sys"
mount -t devtmpfs devtmpfs "$R/dev" || die "mount devtmpfs"
mkdir -p "$R/dev/pts" "$R/dev/shm"
mount -t devpts -o newinstance,ptmxmode=0666 devpts "$R/dev/pts" || die "mount devpts"
# POSIX semaphores of multiprocessing live in /dev/shm.
mount -t tmpfs -o mode=1777 shm "$R/dev/shm" || die "mount /dev/shm"
mount -t tmpfs -o mode=0755 run "$R/run" || die "mount /run"
mkdir -p "$R/run/ehss-results"
mount -t 9p -o "$P9OPTS" results "$R/run/ehss-results" || die "mount 9p results"
say ROOT-READY

chroot "$R" /bin/bash /run/ehss-results/guest-cmd.sh
rc=$?
echo "EHSS_VCAN_STATUS=$rc"
sync
umount "$R/run/ehss-results"
poweroff -f
