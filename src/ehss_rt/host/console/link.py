"""The console's side of the host link: one telemetry subscriber, one read-only client
that polls `status` (and notices a lost or restarted service), one commanding client
that holds the claim for the page that asked for it. Plain threads and locks: the web
server's event loop only reads what is here, or calls `command` in a worker thread.

State owned here: the last `window_s` of samples (numpy batches), the latest status and
health, the connection state and its event log, the recording in progress.
"""

from __future__ import annotations

import collections
import contextlib
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehss_rt.channel.client import ChannelError, Client
from ehss_rt.host.connect import Endpoints
from ehss_rt.host.console.decimate import SERIES, minmax_bins
from ehss_rt.host.console.run_report import RunReport
from ehss_rt.host.recorded_run import Recording

# display units on the wire: mm, V, MPa
SCALE = {"ref": 1e3, "x": 1e3, "e": 1e3, "u": 1.0, "p1": 1e-6, "p2": 1e-6}
STATUS_PERIOD_S = 0.2
LOST_AFTER_S = 1.5  # no status answer and no telemetry this long: the service is lost
RECORDING_NAME = re.compile(r"^console-[0-9T-]+(-\d+)?\.(csv|npz)$")


@dataclass
class Batch:
    t: np.ndarray
    seq0: int
    cols: dict[str, np.ndarray]


@dataclass
class LinkState:
    connected: bool = False
    since: float = field(default_factory=time.time)  # wall time of the last change
    hello: dict[str, Any] = field(default_factory=dict)
    status: dict[str, Any] = field(default_factory=dict)
    health: dict[str, Any] = field(default_factory=dict)
    restarts: int = 0


class ServiceLink:
    def __init__(self, ep: Endpoints, window_s: float = 10.0,
                 record_dir: str | Path = "console-recordings",
                 record_max_s: float = 600.0) -> None:
        self.ep = ep
        self.window_s = window_s
        self.record_dir = Path(record_dir)
        self.record_max_s = record_max_s  # in samples at the service's rate (hello)
        self.run: RunReport | None = None  # the trajectory started from this page
        self.last_run: dict[str, Any] | None = None
        self.cmd: Client = ep.client(name="ehss-host console")
        self.ro: Client = Client(ep.command, timeout=0.5, name="ehss-host console (read)",
                                 server_key=ep.server_key, client_secret=ep.client_secret)
        self._lock = threading.Lock()  # guards everything below
        self.state = LinkState()
        self._batches: collections.deque[Batch] = collections.deque()
        self.events: collections.deque[tuple[float, str]] = collections.deque(maxlen=50)
        self.lost_samples = 0
        self._next_seq: int | None = None
        self._last_rx = 0.0  # monotonic time of the last telemetry message
        self._offsets: collections.deque[float] = collections.deque(maxlen=50)
        self.claimed = False  # does this console hold the service's claim
        self.recording: Recording | None = None
        self._full_recording: Recording | None = None  # stopped at its limit, not saved yet
        self.recording_started = 0.0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ life

    def start(self) -> None:
        for fn, name in ((self._telemetry_loop, "console-telemetry"),
                         (self._status_loop, "console-status")):
            th = threading.Thread(target=fn, name=name, daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2.0)
        if self.claimed:
            with contextlib.suppress(ChannelError):  # a motion in progress ends: it holds
                self.cmd.request("release", timeout=0.5)
        self.cmd.close()
        self.ro.close()

    def event(self, text: str) -> None:
        with self._lock:
            self.events.append((time.time(), text))

    # ------------------------------------------------------------------ telemetry

    def _telemetry_loop(self) -> None:
        sub = self.ep.telemetry_sub(health=True)
        try:
            while not self._stop.is_set():
                got = sub.recv(0.1)
                if got is None:
                    continue
                kind, msg = got
                self._last_rx = time.monotonic()
                if kind == "telemetry":
                    self._add_batch(msg)
                elif kind == "health":
                    with self._lock:
                        self.state.health = msg
        finally:
            sub.close()

    def _add_batch(self, msg: dict[str, Any]) -> None:
        raw = msg["cols"]
        seq0, n = int(msg["seq0"]), int(msg["n"])
        if n == 0:
            return
        cols = {s: np.asarray(raw[s], dtype=float) * SCALE[s] for s in SERIES}
        t = np.asarray(raw["t"], dtype=float)
        with self._lock:
            if self._next_seq is not None and seq0 < self._next_seq - n:
                self._batches.clear()  # sequence went back: the service restarted
                self._next_seq = None
            if self._next_seq is not None and seq0 > self._next_seq:
                self.lost_samples += seq0 - self._next_seq
            self._next_seq = seq0 + n
            self._batches.append(Batch(t, seq0, cols))
            horizon = t[-1] - self.window_s - 1.0
            while self._batches and self._batches[0].t[-1] < horizon:
                self._batches.popleft()
            rec = self.recording
            if self.run is not None:
                self.run.add(raw["t"], raw["state"])
            if rec is not None:
                rec.add_batch(raw)
                if len(rec) >= self.record_max_samples:
                    self.events.append((time.time(), "recording reached its limit; "
                                        "press Stop recording to save it"))
                    self.recording = None
                    self._full_recording = rec

    def bins(self, dt: float, k_from: int | None) -> dict[str, Any]:
        """Completed bins from k_from on (None: the whole window) for one page."""
        with self._lock:
            batches = list(self._batches)
        if not batches:
            return {"k0": None, "n": 0}
        t_end = batches[-1].t[-1]
        k_to = math.floor(t_end / dt)  # bin k_to is still filling
        lo = k_to - math.ceil(self.window_s / dt)
        if k_from is None or k_from > k_to:  # first frame, or loop time went back (restart)
            k_from = lo
        k_from = max(k_from, lo)
        if k_from >= k_to:
            return {"k0": k_from, "n": 0}
        t_from = k_from * dt
        sel = [b for b in batches if b.t[-1] >= t_from]
        t = np.concatenate([b.t for b in sel])
        cols = {s: np.concatenate([b.cols[s] for b in sel]) for s in SERIES}
        k, mm = minmax_bins(t, cols, dt, k_from, k_to)
        return {"k0": k_from, "k_to": k_to, "k": k, "mm": mm, "t_last": float(t_end)}

    def error_stats(self, seconds: float = 1.0) -> dict[str, float] | None:
        """max |e| and rms e [mm] over the last `seconds` of samples."""
        with self._lock:
            batches = list(self._batches)
        if not batches:
            return None
        t_end = batches[-1].t[-1]
        sel = [b for b in batches if b.t[-1] >= t_end - seconds]
        t = np.concatenate([b.t for b in sel])
        e = np.concatenate([b.cols["e"] for b in sel])[t > t_end - seconds]
        e = e[np.isfinite(e)]
        if e.size == 0:
            return None
        return {"max_abs_mm": float(np.max(np.abs(e))), "rms_mm": float(np.sqrt(np.mean(e * e))),
                "seconds": seconds}

    # ------------------------------------------------------------------ status

    def _status_loop(self) -> None:
        last_ok = 0.0
        last_t = -1.0
        while not self._stop.wait(STATUS_PERIOD_S):
            try:
                st = self.ro.status()
            except (ChannelError, OSError):
                st = None
            now = time.monotonic()
            if st is not None:
                got = time.time()
                restarted = float(st.get("t", 0.0)) < last_t
                last_t = float(st.get("t", 0.0))
                if not self.state.connected or restarted or not self.state.hello:
                    self._reconnected(restarted)
                self._run_check(st)
                with self._lock:
                    self.state.status = st
                    if restarted:
                        self._offsets.clear()
                    # the service answers with its loop time; wall clock of loop time 0 is
                    # at least this (delays only add, so keep the smallest)
                    self._offsets.append(got - last_t)
                last_ok = now
            elif self.state.connected and now - max(last_ok, self._last_rx) > LOST_AFTER_S:
                with self._lock:
                    self.state.connected = False
                    self.state.since = time.time()
                self.event(f"service not answering at {self.ep.command}; reconnecting")

    def _reconnected(self, restarted: bool) -> None:
        try:
            hello = self.ro.hello()
            self.cmd.hello()  # the commanding client's name, shown as commander in health
        except ChannelError:
            return
        was = self.state.hello
        with self._lock:
            self.state.hello = hello
            self.state.connected = True
            self.state.since = time.time()
            if restarted:
                self.state.restarts += 1
                self._batches.clear()
                self._next_seq = None
        if restarted and self.claimed:
            self.claimed = False
            self.event("claim lost: the service restarted (claim again to command)")
        if was:
            self.event("service back" + (" (restarted)" if restarted else ""))
        else:
            self.event(f"connected to {hello.get('server')} {hello.get('version')} at "
                       f"{self.ep.command}")

    @property
    def record_max_samples(self) -> int:
        rate = float(self.state.hello.get("rate_hz") or 1000.0)
        return int(self.record_max_s * rate)

    def _run_check(self, st: dict[str, Any]) -> None:
        """Close the page's run report once the motion is over, and say how it went."""
        run = self.run
        if run is None or not run.over(st):
            return
        with self._lock:
            self.run = None
            self.last_run = run.summary(st)
            self.events.append((time.time(), run.line(st)))

    def wall_of(self, t_loop: float) -> float | None:
        """Wall-clock time of loop time t_loop (same machine's clock), or None."""
        with self._lock:
            return (min(self._offsets) + t_loop) if self._offsets else None

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            s = self.state
            rec = self.recording
            return {
                "connected": s.connected, "since": s.since, "status": s.status,
                "health": s.health, "restarts": s.restarts, "lost_samples": self.lost_samples,
                "claimed": self.claimed,
                "controller_names": s.hello.get("controller_names") or [],
                "server": {k: s.hello.get(k) for k in ("server", "version", "curve")},
                "recording": None if rec is None else {
                    "samples": len(rec), "started": self.recording_started},
                "events": list(self.events), "last_run": self.last_run,
            }

    # ------------------------------------------------------------------ commands

    def command(self, type: str, **fields: Any) -> dict[str, Any]:
        """One request on the commanding client; raises ChannelError with the service's
        code and message."""
        if type == "claim":
            data = self.cmd.claim(heartbeat=False)  # the page's heartbeats keep it
            self.claimed = True
            return data
        try:
            data = self.cmd.request(type, **fields)
        except ChannelError as exc:
            if exc.code == "not_claimed" and self.claimed:
                self.claimed = False
                self.event("claim lost: " + exc.message)
            raise
        if type == "release":
            self.claimed = False
        if type == "start":  # report it when it is over (samples per state, fault)
            names = list(self.state.hello.get("state_names") or ())
            with self._lock:
                self.run = RunReport(str(data.get("name")), float(data.get("t0", 0.0)),
                                     names)
        return data

    # ------------------------------------------------------------------ recording

    def start_recording(self) -> None:
        hello = self.state.hello
        fields = tuple(hello.get("telemetry_fields") or ())
        if not fields:
            raise ChannelError("not_running", "not connected to the service yet")
        try:
            config = self.ro.request("config")
        except ChannelError:
            config = None
        meta = {"source": "ehss-host console", "service": {k: hello.get(k) for k in (
            "server", "version", "protocol")}, "config": config,
            "state_names": hello.get("state_names"), "fault_codes": hello.get("fault_codes"),
            "controller_names": hello.get("controller_names")}
        with self._lock:
            self._full_recording = None
            self.recording = Recording(fields, meta)
            self.recording_started = time.time()

    def stop_recording(self, suffix: str = ".csv") -> Path:
        with self._lock:
            rec = self.recording or self._full_recording
            self.recording = self._full_recording = None
            started = self.recording_started
        if rec is None:
            raise ChannelError("bad_args", "no recording in progress")
        stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(started))
        path = self.record_dir / f"console-{stamp}{suffix}"
        n = 1
        while path.exists():
            path = self.record_dir / f"console-{stamp}-{n}{suffix}"
            n += 1
        return rec.save(path)

    def recordings(self) -> list[dict[str, Any]]:
        if not self.record_dir.is_dir():
            return []
        out = []
        for p in sorted(self.record_dir.iterdir(), reverse=True):
            if RECORDING_NAME.match(p.name):
                out.append({"name": p.name, "bytes": p.stat().st_size})
        return out

    def recording_path(self, name: str) -> Path | None:
        """The file for a download, only for names this console wrote (no traversal)."""
        if not RECORDING_NAME.match(name):
            return None
        p = self.record_dir / name
        return p if p.is_file() else None
