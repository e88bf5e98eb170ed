#!/usr/bin/env bash
# Bring up a virtual CAN interface on a Linux host whose kernel has vcan (most do; this
# project's CI machines do not, see tests/vcan/run-suite.sh for the VM it boots there).
#
#   sudo deploy/vcan-up.sh            # vcan0
#   sudo deploy/vcan-up.sh vcan1      # another name
#   sudo deploy/vcan-up.sh --down     # remove vcan0
#
# Then: ehss-rt rig-emulator --config deploy/vcan.toml & ehss-rt serve --config
# deploy/vcan.toml --activate, and `candump -L vcan0` (Debian/Ubuntu: can-utils) to watch.
set -euo pipefail

down=0
if [ "${1:-}" = "--down" ]; then
    down=1
    shift
fi
dev="${1:-vcan0}"

if [ "$(id -u)" -ne 0 ]; then
    echo "vcan-up: needs root (ip link add / modprobe): sudo $0 $*" >&2
    exit 1
fi

if [ "$down" -eq 1 ]; then
    ip link delete dev "$dev" 2>/dev/null && echo "vcan-up: $dev removed" || echo "vcan-up: no $dev"
    exit 0
fi

if ! ip link show dev "$dev" >/dev/null 2>&1; then
    if ! modprobe vcan 2>/dev/null && ! grep -qw vcan /proc/modules; then
        echo "vcan-up: cannot load the vcan module (no /lib/modules/$(uname -r)?);" \
             "use the VM suite: bash tests/vcan/run-suite.sh" >&2
        exit 2
    fi
    ip link add dev "$dev" type vcan
fi
ip link set up "$dev"
# a larger transmit queue: the default 10 frames overflows when a process stalls
ip link set dev "$dev" txqueuelen 1000
ip -details link show dev "$dev"
echo "vcan-up: $dev is up"
