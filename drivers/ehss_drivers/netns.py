"""A private network namespace for python-can's udp_multicast between processes.

In the machine's own namespace the multicast group routes to eth0 and frames would leave
the machine; inside a namespace that has only ``lo`` (with 224.0.0.0/4 routed to it)
nothing can. Created and deleted by whoever needs it (the CAN benchmark, the
multi-process tests); ``ip netns exec NAME ...`` runs a process inside.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from types import TracebackType


def netns_unavailable_reason() -> str | None:
    """None when a private namespace can be made here, else exactly why not."""
    if os.geteuid() != 0:
        return f"needs root for `ip netns add` (euid {os.geteuid()})"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) not found on PATH"
    probe = f"ehss-probe-{uuid.uuid4().hex[:8]}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "delete", probe], capture_output=True)
    return None


class PrivateNetns:
    """``with PrivateNetns() as ns: subprocess.Popen(ns.cmd([...]))``."""

    def __init__(self, prefix: str = "ehss") -> None:
        self.name = f"{prefix}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self._made = False

    def _ip(self, *args: str) -> None:
        r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
        if r.returncode != 0:
            raise RuntimeError(f"`ip {' '.join(args)}` failed: {r.stderr.strip()}")

    def __enter__(self) -> PrivateNetns:
        self._ip("netns", "add", self.name)
        self._made = True
        try:
            self._ip("netns", "exec", self.name, "ip", "link", "set", "lo", "up")
            self._ip("netns", "exec", self.name, "ip", "route", "add", "224.0.0.0/4", "dev", "lo")
        except Exception:
            self.delete()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.delete()

    def cmd(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *argv]

    def delete(self) -> None:
        if self._made:
            subprocess.run(["ip", "netns", "delete", self.name], capture_output=True)
            self._made = False
