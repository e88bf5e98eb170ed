"""Real processes for the console tests: `ehss-rt serve` on the simulated rig (fixed free
loopback ports, so it can be restarted where the console expects it) and `ehss-host
console`. (A module of its own name: every test folder has a `conftest`.)"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from ehss_rt.apps.demo import ServeProcess, _python_cmd

CHROMIUM = os.environ.get("EHSS_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
_URL = re.compile(r"ehss-host console: (http://\S+)")

# Timing is not under test: a loaded machine may miss many periods in a row, which must
# not latch an overrun fault in the middle of a console test, and may starve the page's
# heartbeats for more than a second (the claim would go, as designed, mid-test).
SERVICE_TOML = """
[loop]
max_consecutive_overruns = 100000
[rig.options]
fault_file = "{drill}"
[channel]
command_port = {cmd}
telemetry_port = {tlm}
heartbeat_timeout_s = 5.0
"""


def missing(reason: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"{reason} (CI=true: the browser tests must run; install it with "
                    "`sudo apt-get install -y chromium`, which `make chromium` does as root, "
                    "and the 'browser' extra with `make venv`)")
    pytest.skip(f"{reason}; install it with `sudo apt-get install -y chromium`")


def free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


class Service:
    """`ehss-rt serve` that can be stopped and started again on the same ports."""

    def __init__(self, d: Path, channel_extra: str = "") -> None:
        self.dir = d
        self.drill = d / "drill"
        cmd, tlm = free_ports(2)
        self.command, self.telemetry = f"tcp://127.0.0.1:{cmd}", f"tcp://127.0.0.1:{tlm}"
        self.config = d / "service.toml"
        self.config.write_text(SERVICE_TOML.format(drill=self.drill, cmd=cmd, tlm=tlm)
                               + channel_extra)
        self.proc: ServeProcess | None = None
        self.starts = 0

    def start(self) -> None:
        self.starts += 1
        self.proc = ServeProcess(self.config, self.dir / f"serve-{self.starts}.log")

    def stop(self) -> dict[str, Any] | None:
        assert self.proc is not None
        final = self.proc.stop()
        self.proc = None
        return final


class ConsoleProcess:
    """`ehss-host console` as a subprocess; learns its URL from its first line."""

    def __init__(self, svc: Service, log: Path, *extra: str) -> None:
        cmd = [*_python_cmd("ehss_rt.host.cli:main"), "console", "--command", svc.command,
               "--telemetry", svc.telemetry, "--port", "0",
               "--record-dir", str(log.parent / "recordings"), *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        self._log = log.open("w")
        self.url = ""
        deadline = time.monotonic() + 30.0
        assert self.proc.stderr is not None
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            self._log.write(line)
            m = _URL.search(line)
            if m:
                self.url = m.group(1)
                break
        if not self.url:
            self.proc.kill()
            raise RuntimeError(f"ehss-host console did not start; see {log}")
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._log.write(line)
            self._log.flush()

    @property
    def base(self) -> str:
        return self.url.split("?")[0]

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.close()
