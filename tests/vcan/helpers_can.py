"""Helpers of the CAN vcan tests: the emulator as a separate process, the service with the
CAN driver in this process, candump capture and its decoding against the DBC.

Every wait is generous: under QEMU/TCG one python-can frame costs about 1 ms and starting
a Python process with numpy/pydantic/cantools takes seconds.
"""

from __future__ import annotations

import contextlib
import re
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from can_ready import can_receivers, wait_bound
from ehss_drivers import frames as F

from ehss_rt.config import Config, load_config
from ehss_rt.procs import EHSS_RT
from ehss_rt.service import Service

ROOT = Path(__file__).resolve().parents[2]
DEPLOY_VCAN_TOML = ROOT / "deploy" / "vcan.toml"
START_TIMEOUT_S = 120.0

# Limits sized for the harness, not for a rig. The suite checks function (frames, codes,
# values, reactions) inside a QEMU/TCG guest on a shared 2-core host: there one
# python-can frame costs ~1 ms of emulated CPU, and the guest as a whole stalls when the
# host is busy (measured: the suite passed 14/14 on a quiet machine and failed on `10
# consecutive overruns` = 500 ms at 20 Hz at load ~1; at load ~5 a run of this suite saw
# 1 s without a fresh period, answers more than 8 SYNCs late rejected by counter, and an
# emulated piston run into its end stop by the real-time plant integrating a stall with
# the last command). Such a stall latches a real fault that says nothing about the CAN
# function under test, so the suite runs the deploy configs plus, in lock-step (the
# tests are about function; a real-time 20 Hz loop kept time for 0-8 of 240 periods in
# the guest at load ~8, the reference then running ahead of the piston):
# - the service's loop in lock-step (loop time = k periods) and the emulators' plants
#   in lock-step (one period per SYNC): a stall moves neither;
# - each period waits up to 1 s for its answers (response_timeout_s; with the 40 ms of
#   0.8 period the loop ran ahead of the slowed emulator: 61 stale periods in a row),
#   so a stale period is 1 s without an answer and 5 in a row are a fault;
# - overruns are not judged (max_consecutive_overruns 100000): in lock-step a
#   period's real length says nothing about function;
# - velocity_trip 100 m/s (the largest allowed: off): the drivers stamp samples with
#   the wall-clock SYNC time, and a lock-step period shorter than its nominal 50 ms
#   inflates the measured velocity by that ratio (a 0.31 m/s trip measured in the guest
#   with the reference at 3 mm/s; 0.16 m/s at 0.4 ms per period over `virtual` on the
#   host). The velocity trip is tested on the host (tests/integration);
# - answers up to 64 SYNCs late are late, not out of order (late_window, the maximum);
#   reject_window 1000 periods (lock-step periods are short);
# - device deadlines (heartbeat consumers, the valve's setpoint timeout) of 10 s, beyond
#   the 6 s the freshness limit takes.
# A test about a limit reads it from the config it runs.
HARNESS: dict[str, dict[str, Any]] = {
    "loop": {"mode": "lockstep", "max_consecutive_overruns": 100000},
    "supervisor": {"max_stale_periods": 5, "velocity_trip": 100.0},
}
_BUS = {"response_timeout_s": 1.0, "heartbeat_timeout_s": 10.0, "reject_window": 1000}
HARNESS_RIG: dict[str, dict[str, Any]] = {
    "can": {**_BUS, "emulator": {"time": "lockstep", "rx_timeout_s": 10.0},
            "late_window": 64},
    "canopen": {**_BUS, "emulator": {"time": "lockstep"}, "rpdo_timeout_ms": 10000},
}


def on_time_errors(t: list[float], e: list[float], period: float,
                   settle_s: float = 2.0) -> list[float]:
    """The tracking errors of the samples that follow `settle_s` of periods on time.

    In the harness's lock-step every period is on time (t steps by one period); in a
    real-time run, after a stall the loop re-phases (its time skips the missed
    deadlines) while a lock-step plant has moved one period: the reference is ahead of
    the piston until the controller catches up (measured 7-11 mm after guest stalls).
    That is timing, not the loop's function: those samples and the settle_s after them
    are left out."""
    need = round(settle_s / period)
    out, run = [], 0
    for i in range(1, len(t)):
        run = run + 1 if t[i] - t[i - 1] < 1.5 * period else 0
        if run >= need:
            out.append(e[i])
    return out

_harness_files: dict[Path, Path] = {}


def harness_toml(src: Path) -> Path:
    """`src` (a deploy config) with the HARNESS limits, written once per session; the
    emulator and the service read the same file."""
    if src not in _harness_files:
        import tomllib

        import tomli_w

        data = tomllib.loads(src.read_text())
        for section, values in HARNESS.items():
            data.setdefault(section, {}).update(values)
        opts = data["rig"].setdefault("options", {})
        for key, value in HARNESS_RIG[data["rig"]["backend"]].items():
            if isinstance(value, dict):
                opts.setdefault(key, {}).update(value)
            else:
                opts[key] = value
        out = Path(tempfile.mkdtemp(prefix="ehss-vcan-")) / f"harness-{src.name}"
        out.write_text(tomli_w.dumps(data))
        _harness_files[src] = out
    return _harness_files[src]


VCAN_TOML = harness_toml(DEPLOY_VCAN_TOML)

# candump -L line: "(1702500000.123456) vcan0 183#393000000700"
_LOG_LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3}|[0-9A-F]{8})#([0-9A-F]*)$")


def vcan_config() -> Config:
    return load_config(VCAN_TOML)


class Emulator:
    """`ehss-rt rig-emulator --config <deploy/vcan.toml + HARNESS> [flags]`, its own
    process."""

    def __init__(self, *flags: str, config: Path = VCAN_TOML) -> None:
        self.proc = subprocess.Popen(
            [*EHSS_RT, "rig-emulator", "--config", str(config), "--stats", *flags],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.stderr: list[str] = []
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read_stderr, daemon=True)
        self._reader.start()
        if not self._ready.wait(START_TIMEOUT_S):
            self.kill()
            pytest.fail(f"rig-emulator not ready within {START_TIMEOUT_S} s: "
                        f"{''.join(self.stderr)[-2000:]}")

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr.append(line)
            if "rig-emulator: ready" in line:
                self._ready.set()
        self._ready.set()  # exited: let the waiter see it

    def inject(self, sig: signal.Signals) -> None:
        """A fault on demand (rig-emulator: SIGUSR1 device fault, SIGUSR2 heartbeats
        stop), so that it comes after the test's set-up however long that took."""
        assert self.proc.poll() is None, "rig-emulator exited"
        self.proc.send_signal(sig)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return out


@contextlib.contextmanager
def emulator(*flags: str, config: Path = VCAN_TOML) -> Iterator[Emulator]:
    emu = Emulator(*flags, config=config)
    try:
        yield emu
    finally:
        emu.stop()


@contextlib.contextmanager
def service(cfg: Config | None = None) -> Iterator[Service]:
    """The controller service with the CAN driver (entry point `can`) in this process."""
    svc = Service(cfg or vcan_config())
    svc.start()
    try:
        yield svc
    finally:
        svc.stop()


def wait_for(cond: Callable[[], bool], timeout: float, what: str,
             detail: Callable[[], object] | None = None) -> None:  # fmt: skip
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.2)  # polling holds the GIL the loop thread needs: not too often
    seen = f" (last seen: {detail()})" if detail is not None else ""
    pytest.fail(f"timed out after {timeout} s waiting for {what}{seen}")


def wait_fresh(svc: Service, n: int = 5, timeout: float = 60.0) -> None:
    """Until the driver has seen n fresh periods (the emulator answers)."""
    rig = svc.rig  # a CanRig: its counters are plain attributes, cheap to read
    wait_for(lambda: rig.count["fresh_periods"] >= n, timeout, f"{n} fresh CAN periods")


def settle(svc: Service, timeout: float = 60.0, clean: int = 20) -> None:
    """Until the loop runs clean: the emulator answers, no rig condition, then `clean`
    fresh periods (1 s at 20 Hz) with no fault. A fault latched meanwhile fails the test
    with its message: it is never reset and tried again (HARNESS sizes the limits)."""
    wait_fresh(svc, 5, timeout)
    rig = svc.rig
    wait_for(lambda: not rig.stats()["conditions"], timeout, "rig conditions to clear",
             lambda: rig.stats()["conditions"])
    assert fault_code(svc) is None, svc.status()["fault"]
    n = rig.count["fresh_periods"]
    wait_fresh(svc, n + clean, timeout)
    assert fault_code(svc) is None, svc.status()["fault"]


def fault_code(svc: Service) -> str | None:
    f = svc.status()["fault"]
    return None if f is None else f["code"]


class Candump:
    """`candump -L vcan0` for the duration of a block; `frames()` parses what it logged."""

    def __init__(self, channel: str) -> None:
        # to a file, not a pipe: a pipe read only at stop() fills at 64 KiB, candump then
        # blocks and the kernel drops what it cannot queue (the CANopen run lost ~50 SYNCs)
        self._log = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 (closed in stop())
        before = can_receivers(channel)
        self.proc = subprocess.Popen(["candump", "-L", channel], stdout=self._log,
                                     stderr=subprocess.DEVNULL, text=True)
        wait_bound(self.proc, channel, before)  # before traffic starts
        self.out = ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._log.seek(0)
        self.out = self._log.read()
        self._log.close()

    def frames(self) -> list[tuple[float, int, bytes]]:
        out = []
        for line in self.out.splitlines():
            m = _LOG_LINE.match(line.strip())
            if m:
                out.append((float(m.group(1)), int(m.group(3), 16), bytes.fromhex(m.group(4))))
        return out


@dataclass
class LoggedFrame:
    t: float
    frame_id: int
    name: str
    values: dict[str, Any]


def decode_log(frames: list[tuple[float, int, bytes]]) -> tuple[list[LoggedFrame], list[int]]:
    """Decode candump frames with cantools straight from the DBC (not the project's codec:
    the DBC's own IDs are the default node ids the vcan config uses)."""
    db = F.load_dbc()
    decoded, unknown = [], []
    for t, fid, data in frames:
        try:
            msg = db.get_message_by_frame_id(fid)
        except KeyError:
            unknown.append(fid)
            continue
        decoded.append(LoggedFrame(t, fid, msg.name, msg.decode(data, decode_choices=False)))
    return decoded, unknown


def cansend(channel: str, frame: str, times: int = 1, gap_s: float = 0.05) -> None:
    """`cansend channel frame`, `times` times, from ONE shell process: forking this (large)
    Python process once per frame would hold the GIL the loop thread needs under TCG."""
    script = f'for i in $(seq {times}); do cansend {channel} {frame} || exit 1; sleep {gap_s}; done'
    r = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"cansend {frame}: {r.stderr}"
