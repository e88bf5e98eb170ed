"""candump's readiness, read from the kernel: candump prints no "ready", but af_can lists
the socket it binds among the device's receivers (/proc/net/can/rcvlist_all). Light (no
project imports), so the smoke tests stay quick to collect."""

from __future__ import annotations

import collections
import subprocess
import time
from pathlib import Path

import pytest

RCVLIST_ALL = Path("/proc/net/can/rcvlist_all")  # af_can: the receivers with no filter


def can_receivers(channel: str) -> collections.Counter[tuple[str, ...]]:
    """The sockets af_can delivers every frame of `channel` to (rows of the device in
    rcvlist_all; candump with no filter registers there when it binds), each as its row
    without the `matches` column, which counts frames: device, can_id, can_mask,
    function, userdata (the socket), ident."""
    if not RCVLIST_ALL.exists():
        pytest.fail(f"{RCVLIST_ALL} missing: the kernel's CAN core (can.ko) has no procfs")
    rows = (ln.split() for ln in RCVLIST_ALL.read_text().splitlines())
    return collections.Counter(tuple(f[:5] + f[6:]) for f in rows
                               if len(f) == 7 and f[0] == channel)


def wait_bound(proc: subprocess.Popen, channel: str,
               before: collections.Counter[tuple[str, ...]], timeout_s: float = 20.0) -> None:
    """Until `proc` (a candump started when `channel` had the receivers `before`) has
    bound its socket: candump prints no "ready", the kernel's receive list shows a new
    receiver (a socket closing meanwhile only removes one). From then on every frame on
    the device is queued to it."""
    deadline = time.monotonic() + timeout_s
    while not can_receivers(channel) - before:
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"candump did not bind on {channel} within {timeout_s} s "
                        f"(exit {proc.poll()})")
        time.sleep(0.01)
