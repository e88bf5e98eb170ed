"""vcan suite settings: every test under tests/vcan is marked `vcan` and needs vcan0.

A vcan test skips with the exact reason when vcan0 is absent (e.g. "no vcan0:
socket(AF_CAN) failed: [Errno 97] Address family not supported by protocol"); inside
the VM harness (EHSS_VCAN_REQUIRED=1) the same condition is a failure instead, so a
broken VM can never turn into a green run of skips.

Fixtures for the suite's tests: `vcan_channel` ("vcan0"), `can_utils` (paths of
candump/cansend, skips naming the missing tool), `vcan_bus` (a python-can socketcan
Bus on vcan0, shut down after the test).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

VCAN_CHANNEL = "vcan0"
_HERE = Path(__file__).resolve().parent
_reason_cache: dict[str, str | None] = {}


def vcan_missing_reason(channel: str = VCAN_CHANNEL) -> str | None:
    """None when `channel` is a usable SocketCAN interface, else why not (exact error)."""
    if channel in _reason_cache:
        return _reason_cache[channel]
    reason: str | None = None
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError) as exc:
        reason = f"no {channel}: socket(AF_CAN) failed: {exc}"
    else:
        try:
            s.bind((channel,))
        except OSError as exc:
            reason = f"no {channel}: bind to {channel} failed: {exc}"
        finally:
            s.close()
    if reason is None and shutil.which("ip"):
        r = subprocess.run(["ip", "link", "show", channel], capture_output=True, text=True)
        if r.returncode != 0:
            reason = f"no {channel}: `ip link show {channel}` failed: {r.stderr.strip()}"
    _reason_cache[channel] = reason
    return reason


def require_vcan(channel: str = VCAN_CHANNEL) -> None:
    """Skip (or, in the VM, fail) the calling test when `channel` is not up."""
    reason = vcan_missing_reason(channel)
    if reason is None:
        return
    if os.environ.get("EHSS_VCAN_REQUIRED") == "1":
        pytest.fail(f"{reason} (EHSS_VCAN_REQUIRED=1: the VM harness must provide it)")
    pytest.skip(reason)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # tryfirst: mark before `-m vcan` / `-m "not vcan"` deselects.
    for item in items:
        if _HERE in Path(str(item.path)).resolve().parents:
            item.add_marker(pytest.mark.vcan)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None:
        require_vcan()


@pytest.fixture
def vcan_channel() -> str:
    require_vcan()
    return VCAN_CHANNEL


@pytest.fixture
def can_utils() -> dict[str, str]:
    """Paths of the can-utils tools the suite uses; skips naming the missing one."""
    tools = {}
    for name in ("candump", "cansend"):
        path = shutil.which(name)
        if path is None:
            msg = f"{name} not found on PATH (Debian package can-utils)"
            if os.environ.get("EHSS_VCAN_REQUIRED") == "1":
                pytest.fail(msg)
            pytest.skip(msg)
        tools[name] = path
    return tools


@pytest.fixture
def vcan_bus(vcan_channel: str) -> Iterator[object]:
    """A python-can socketcan Bus on vcan0 (receives its own sends only if asked)."""
    import can

    bus = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        yield bus
    finally:
        bus.shutdown()
