"""The fixed-rate scheduler: absolute deadlines, sleep-then-spin wake-up, lateness and
compute histograms, overrun policy. It knows no controller: it calls a body once per
period and measures it.

Wake-up (measured on the development VMs; README "Benchmarks"): `time.sleep` alone wakes
~100 us late with a long tail; sleeping until `spin_us` before the deadline and spinning
on `perf_counter` for the rest gives sub-microsecond median lateness on these VMs.

Overrun policy: a period whose work ends after the next deadline is an overrun. It is
counted, and the loop re-phases (next deadline = now + period) instead of catching up in
a burst of back-to-back periods. `max_consecutive_overruns` in a row is reported to the
owner (the service turns it into a latched fault); the loop itself keeps running.

Lock-step mode does not sleep: virtual time advances exactly one period per iteration,
for deterministic tests and faster-than-real-time runs. A period whose real compute time
exceeds the period still counts as an overrun there, so the overrun path is testable.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class LoopConfig(BaseModel):
    """``[loop]``: rate, wake-up technique and the real-time settings asked for."""

    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(
        1000.0, ge=1.0, le=10000.0, description="loop rate [Hz]; 20 Hz suits an emulated CPU"
    )
    mode: Literal["realtime", "lockstep"] = Field(
        "realtime", description="realtime: wall-clock deadlines; lockstep: virtual time"
    )
    spin_us: float = Field(
        200.0, ge=0.0, le=5000.0, description="spin on perf_counter for the last spin_us"
    )
    sched_fifo: int = Field(0, ge=0, le=99, description="SCHED_FIFO priority, 0 = off")
    cpu_affinity: list[int] = Field(
        default_factory=list, description="CPUs the loop thread is pinned to; [] = any"
    )
    mlockall: bool = Field(False, description="lock all current and future pages in RAM")
    gc: Literal["normal", "freeze", "disable"] = Field(
        "freeze",
        description="normal: untouched; freeze: gc.freeze() at start (older objects are "
        "never scanned again); disable: gc.freeze() + gc.disable()",
    )
    max_consecutive_overruns: int = Field(
        10, ge=1, le=100000, description="this many overruns in a row is a fault"
    )
    switch_interval_us: float = Field(
        100.0,
        ge=0.0,
        le=100000.0,
        description="sys.setswitchinterval while the loop runs: a thread that holds the "
        "GIL gives it up to the woken loop within this time (CPython's 5 ms default would "
        "be loop lateness); 0 = leave unchanged",
    )

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


class Histogram:
    """Fixed bins of `bin_us` up to `max_us` plus one overflow bin; nothing allocated per
    sample. Percentiles report the bin centre (the max for the overflow bin)."""

    __slots__ = ("bin_us", "bins", "count", "inv_bin", "max", "n_bins", "total")

    def __init__(self, max_us: float = 10000.0, bin_us: float = 1.0) -> None:
        self.bin_us = bin_us
        self.inv_bin = 1.0 / bin_us
        self.n_bins = int(max_us / bin_us)
        self.bins = [0] * (self.n_bins + 1)
        self.count = 0
        self.max = 0.0
        self.total = 0.0

    def add(self, us: float) -> None:
        if us < 0.0:
            us = 0.0
        i = int(us * self.inv_bin)
        if i > self.n_bins:
            i = self.n_bins
        self.bins[i] += 1
        self.count += 1
        self.total += us
        if us > self.max:
            self.max = us

    def clear(self) -> None:
        for i in range(len(self.bins)):
            self.bins[i] = 0
        self.count = 0
        self.max = 0.0
        self.total = 0.0

    def count_above(self, us: float) -> int:
        """Samples in bins starting at or above `us` (exact to one bin)."""
        i = min(int(us * self.inv_bin), self.n_bins)
        return sum(self.bins[i:])

    def percentiles(self, qs: tuple[float, ...]) -> list[float]:
        """Percentiles for qs in [0, 100], one cumulative pass (off the loop thread)."""
        out = [0.0] * len(qs)
        n = self.count
        if n == 0:
            return out
        bins = list(self.bins)  # snapshot: the loop thread may be adding
        targets = [max(1, int(-(-q * n // 100))) for q in qs]  # ceil, at least 1
        order = sorted(range(len(qs)), key=lambda k: targets[k])
        cum, j = 0, 0
        for i, c in enumerate(bins):
            cum += c
            while j < len(order) and cum >= targets[order[j]]:
                k = order[j]
                out[k] = self.max if i == self.n_bins else min((i + 0.5) * self.bin_us, self.max)
                j += 1
            if j == len(order):
                break
        for k in order[j:]:
            out[k] = self.max
        return out

    def summary(self, qs: tuple[float, ...] = (50.0, 99.0, 99.9)) -> dict[str, float]:
        names = {50.0: "p50", 99.0: "p99", 99.9: "p999"}
        vals = self.percentiles(qs)
        d = {names.get(q, f"p{q:g}"): round(v, 1) for q, v in zip(qs, vals, strict=True)}
        d["max"] = round(self.max, 1)
        return d


# --- real-time settings: asked vs granted ------------------------------------------------

_MCL_CURRENT, _MCL_FUTURE = 1, 2


def _mlockall() -> str:
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            return f"refused: {os.strerror(ctypes.get_errno())}"
    except (OSError, AttributeError) as exc:
        return f"unavailable: {exc}"
    return "granted"


def apply_rt(cfg: LoopConfig) -> dict[str, dict[str, Any]]:
    """Apply the real-time settings on the CALLING thread (the loop thread: SCHED_FIFO
    and affinity are per thread on Linux; mlockall and gc are per process) and report,
    for each, what was asked and what was granted. Never raises: a refused setting is
    reported and the loop runs without it."""
    rep: dict[str, dict[str, Any]] = {}
    # SCHED_FIFO
    if cfg.sched_fifo > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.sched_fifo))
            pol = os.sched_getscheduler(0)
            granted = (
                f"SCHED_FIFO {os.sched_getparam(0).sched_priority}"
                if pol == os.SCHED_FIFO
                else f"policy {pol}"
            )
        except (OSError, AttributeError) as exc:
            granted = f"refused: {exc}"
        rep["sched"] = {"asked": f"SCHED_FIFO {cfg.sched_fifo}", "granted": granted}
    else:
        rep["sched"] = {"asked": "SCHED_OTHER", "granted": "SCHED_OTHER"}
    # CPU affinity
    if cfg.cpu_affinity:
        try:
            os.sched_setaffinity(0, cfg.cpu_affinity)
            granted_cpus: Any = sorted(os.sched_getaffinity(0))
        except (OSError, ValueError, AttributeError) as exc:
            granted_cpus = f"refused: {exc}"
        rep["affinity"] = {"asked": list(cfg.cpu_affinity), "granted": granted_cpus}
    else:
        try:
            cpus: Any = sorted(os.sched_getaffinity(0))
        except AttributeError:
            cpus = "unknown"
        rep["affinity"] = {"asked": "any", "granted": cpus}
    # mlockall
    rep["mlock"] = {
        "asked": cfg.mlockall,
        "granted": _mlockall() if cfg.mlockall else "not asked",
    }
    # garbage collector
    if cfg.gc == "normal":
        g = "normal"
    else:
        gc.collect()
        gc.freeze()  # everything alive now goes to the permanent generation
        if cfg.gc == "disable":
            gc.disable()
            g = "frozen+disabled"
        else:
            g = "frozen"
    rep["gc"] = {"asked": cfg.gc, "granted": g}
    # GIL hand-over: other threads (host link, logging) must yield to the woken loop
    if cfg.switch_interval_us > 0.0:
        global _saved_switch
        if _saved_switch is None:
            _saved_switch = sys.getswitchinterval()
        sys.setswitchinterval(cfg.switch_interval_us * 1e-6)
    rep["switch_interval_us"] = {
        "asked": cfg.switch_interval_us or "unchanged",
        "granted": round(sys.getswitchinterval() * 1e6, 1),
    }
    return rep


_saved_switch: float | None = None


def restore_gc(cfg: LoopConfig) -> None:
    """Undo the process-wide settings (gc, switch interval) when the loop ends."""
    global _saved_switch
    if cfg.gc == "disable":
        gc.enable()
    if cfg.gc != "normal":
        gc.unfreeze()
    if _saved_switch is not None:
        sys.setswitchinterval(_saved_switch)
        _saved_switch = None


# --- the scheduler ---------------------------------------------------------------------

# body(k, t, lateness_us) -> compute_us. k: period index; t: loop time [s] (virtual in
# lock-step); lateness_us: wake-up - deadline. The body returns the compute time it wants
# recorded (wake-up to the end of rig.write, minus simulated physics).
Body = Callable[[int, float, float], float]


class FixedRateLoop:
    """Runs `body` at `rate_hz` until `stop()` or `max_periods`. Statistics are plain
    attributes readable from any thread (a snapshot may be one period stale)."""

    def __init__(
        self,
        cfg: LoopConfig,
        body: Body,
        on_overruns: Callable[[int, int], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.period = cfg.period
        self.body = body
        self.on_overruns = on_overruns  # (period k, consecutive count)
        self.lateness = Histogram()
        self.compute = Histogram()
        self.periods = 0
        self.overruns = 0
        self.consecutive_overruns = 0
        self.max_consecutive_overruns_seen = 0
        self.overrun_faults = 0
        self.rt: dict[str, dict[str, Any]] = {}
        self._running = False
        self.t = 0.0
        # perf_counter time of the deadline the loop waits for, or whose period it runs
        # (real-time mode; NaN otherwise): the one value other threads time their work by
        # (channel/phase.py)
        self.deadline = math.nan

    def stop(self) -> None:
        self._running = False

    @property
    def running(self) -> bool:
        return self._running

    def run(self, max_periods: int | None = None, apply_settings: bool = True,
            before_first: Callable[[], None] | None = None) -> None:
        """Run on the calling thread. Real-time settings are applied here (per thread),
        then `before_first` (the service opens its rig there: the first period follows at
        once, not after the settings' 30-60 ms of gc.collect, which outlasted a valve's
        setpoint timeout); an exception from it ends the run before any period."""
        if apply_settings:
            self.rt = apply_rt(self.cfg)
        self._running = True
        try:
            if before_first is not None:
                before_first()
            if self.cfg.mode == "lockstep":
                self._run_lockstep(max_periods)
            else:
                self._run_realtime(max_periods)
        finally:
            self._running = False
            self.deadline = math.nan
            if apply_settings:
                restore_gc(self.cfg)

    def _overrun(self, k: int) -> None:
        self.overruns += 1
        c = self.consecutive_overruns = self.consecutive_overruns + 1
        if c > self.max_consecutive_overruns_seen:
            self.max_consecutive_overruns_seen = c
        if c == self.cfg.max_consecutive_overruns:
            self.overrun_faults += 1
            if self.on_overruns is not None:
                self.on_overruns(k, c)

    def _run_realtime(self, max_periods: int | None) -> None:
        perf, sleep = time.perf_counter, time.sleep
        period = self.period
        spin = self.cfg.spin_us * 1e-6
        body = self.body
        lat_add, comp_add = self.lateness.add, self.compute.add
        limit = -1 if max_periods is None else max_periods
        t0 = perf()
        deadline = t0 + period
        k = 0
        while self._running and k != limit:
            self.deadline = deadline
            # sleep, then spin on perf_counter for the last `spin` seconds
            now = perf()
            dt = deadline - now - spin
            if dt > 0.0:
                sleep(dt)
            now = perf()
            while now < deadline:
                now = perf()
            lat_us = (now - deadline) * 1e6
            self.t = t = deadline - t0
            comp_add(body(k, t, lat_us))
            lat_add(lat_us)
            k += 1
            self.periods = k
            end = perf()
            deadline += period
            if end > deadline:
                # overrun: count it and re-phase, never catch up in a burst
                self._overrun(k - 1)
                deadline = end + period
            else:
                self.consecutive_overruns = 0

    def _run_lockstep(self, max_periods: int | None) -> None:
        perf = time.perf_counter
        period = self.period
        body = self.body
        lat_add, comp_add = self.lateness.add, self.compute.add
        limit = -1 if max_periods is None else max_periods
        k = 0
        while self._running and k != limit:
            start = perf()
            self.t = t = k * period
            comp_add(body(k, t, 0.0))
            lat_add(0.0)
            k += 1
            self.periods = k
            if perf() - start > period:
                self._overrun(k - 1)
            else:
                self.consecutive_overruns = 0

    def stats(self) -> dict[str, Any]:
        return {
            "rate_hz": self.cfg.rate_hz,
            "mode": self.cfg.mode,
            "periods": self.periods,
            "lateness_us": self.lateness.summary(),
            "compute_us": self.compute.summary((50.0, 99.0)),
            "late_over_1ms": self.lateness.count_above(1000.0),
            "overruns": self.overruns,
            "max_consecutive_overruns": self.max_consecutive_overruns_seen,
            "overrun_faults": self.overrun_faults,
            "rt": self.rt,
        }


def measure_floor(cfg: LoopConfig, periods: int) -> Histogram:
    """The bare timing floor: the same sleep-then-spin wake-up with an empty body."""
    floor = FixedRateLoop(cfg.model_copy(update={"mode": "realtime"}), lambda k, t, lat: 0.0)
    floor.run(max_periods=periods, apply_settings=False)
    return floor.lateness
