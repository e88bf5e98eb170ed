"""Open the python-can Bus named by ``[rig.options]``, or fail with one error naming the key.

Used by the driver and by the rig emulator, so both ends open the bus the same way.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from typing import Any

import can

from ehss_drivers.options import BusOptions
from ehss_rt.rig import RigError

# Interfaces that take no bitrate argument (the kernel or nothing sets it).
_NO_BITRATE = {"socketcan", "virtual", "udp_multicast"}


def _ip(*args: str) -> subprocess.CompletedProcess[str] | None:
    if shutil.which("ip") is None:
        return None
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=5)


def check_udp_route(group: str) -> None:
    """udp_multicast is only allowed where the group routes over `lo`: inside a private
    network namespace. In the machine's own namespace it would go out of eth0."""
    r = _ip("route", "get", group)
    if r is None:
        raise RigError("bus_open", "rig.options.interface: udp_multicast needs `ip` to check "
                       "the multicast route; not found")
    if r.returncode != 0 or " dev lo" not in r.stdout:
        route = (r.stdout or r.stderr).strip()
        raise RigError(
            "bus_open",
            f"rig.options.interface: udp_multicast group {group} routes as {route!r}, not via "
            "lo: frames would leave this machine. Run inside a private network namespace "
            "(ip netns add N; ip netns exec N ip link set lo up; ip netns exec N ip route add "
            "224.0.0.0/4 dev lo) or set rig.options.check_udp_route = false on an isolated host",
        )


def check_socketcan_link(channel: str, bitrate: int) -> None:
    """On a real CAN interface the link must be up at the configured bitrate."""
    r = _ip("-details", "-json", "link", "show", "dev", channel)
    if r is None or r.returncode != 0:
        return  # python-can's own error (no such device) is clearer; see open_bus
    try:
        link = json.loads(r.stdout)[0]
    except (ValueError, IndexError):
        return
    kind = link.get("linkinfo", {}).get("info_kind")
    if kind != "can":
        return  # vcan / other: no bit timing
    if "UP" not in link.get("flags", []):
        raise RigError(
            "bus_open",
            f"rig.options.channel: {channel} is down; bring it up with "
            f"`ip link set {channel} up type can bitrate {bitrate}`",
        )
    actual = link.get("linkinfo", {}).get("info_data", {}).get("bittiming", {}).get("bitrate")
    if actual is not None and int(actual) != bitrate:
        raise RigError(
            "bus_open",
            f"rig.options.bitrate: {channel} runs at {actual} bit/s, config says {bitrate}",
        )


def open_bus(opts: BusOptions) -> can.BusABC:
    kwargs: dict[str, Any] = dict(opts.bus_kwargs)
    if opts.interface not in _NO_BITRATE:
        kwargs.setdefault("bitrate", opts.bitrate)
    if opts.interface == "udp_multicast":
        if opts.check_udp_route:
            check_udp_route(opts.channel)
        kwargs.setdefault("fd", False)
    if opts.interface == "socketcan":
        check_socketcan_link(opts.channel, opts.bitrate)
    try:
        return can.Bus(interface=opts.interface, channel=opts.channel, **kwargs)
    except (can.CanInterfaceNotImplementedError, ImportError) as exc:
        raise RigError(
            "bus_open", f"rig.options.interface: python-can interface {opts.interface!r} "
            f"is not available: {exc}"
        ) from None
    except (can.CanError, OSError, ValueError, TypeError) as exc:
        raise RigError(
            "bus_open",
            f"rig.options.channel: cannot open {opts.interface} channel {opts.channel!r}: {exc}",
        ) from None
