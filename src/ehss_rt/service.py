"""The controller service: the composition root. It builds the collaborators from the
config and runs their period on its own thread; everything else happens off it.

Collaborators (each owns its state; in the spirit of ros2_control's split):
- `rig` (ehss_rt.rig): the axis' I/O;
- `sup` (ehss_rt.supervisor): lifecycle states and transitions, every trip, the latched
  fault, the limits and the safe output;
- `core` (ehss_rt.period.Period): estimator, reference selector (ehss_rt.reference.selector)
  and controller slot (ehss_rt.controller_slot): the maths the offline runner shares;
- `loop` (ehss_rt.loop): the fixed-rate scheduler; `telemetry` (ehss_rt.telemetry): the
  ring one sample per period goes to;
- the command table (ehss_rt.commands): `call()` validates and builds anything heavy on
  the CALLER's thread, then puts a small request on a deque that the loop drains without
  blocking at the end of each period; the loop applies it and answers through the
  request's event.

Nothing raises out of the loop: every period is wrapped, and an exception there is a
latched fault with the safe output applied.

One period, as the data flows:
  rig.read -> supervisor check -> estimate -> reference -> control -> limit / safe
  output -> rig.write -> one telemetry sample -> poll the command queue.
"""

from __future__ import annotations

import collections
import threading
import time

from ehss_rt.capacity import CapacityMonitor
from ehss_rt.commands import COMMANDS_PER_PERIOD, OPS, Op, Request
from ehss_rt.config import Config, ConfigError
from ehss_rt.controllers.bounds import out_of_bounds
from ehss_rt.errors import ServiceError
from ehss_rt.loop import FixedRateLoop, Histogram
from ehss_rt.period import Period
from ehss_rt.rig import Command, Measurement, Rig, load_backend
from ehss_rt.supervisor import (
    ACTIVE,
    F_CONTROLLER,
    F_DIVERGED,
    F_INTERNAL,
    F_OVERRUNS,
    F_RIG_READ,
    F_RIG_WRITE,
    FAULT,
    FAULT_CODES,
    STATE_NAMES,
    UNCONFIGURED,
    Supervisor,
)
from ehss_rt.telemetry import CONTROLLER_INDEX, RING_CAPACITY, TelemetryRing

# how long a lock-step period marked by Service.wait_at waits for its request [s]: the
# caller's thread may be descheduled on a loaded machine; the loop then goes on
WAIT_AT_TIMEOUT_S = 30.0


class Service:
    """The 1 kHz service (module docstring)."""

    def __init__(self, config: Config, rig: Rig | None = None,
                 telemetry_capacity: int = RING_CAPACITY) -> None:
        self.config = config
        check_gain_bounds(config)
        dt = config.loop.period
        if rig is None:
            try:
                cls = load_backend(config.rig.backend)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            rig = cls.from_config(config)
        rig.set_frame(config.rig)  # [rig] offset, signs: once here, for every backend
        self.rig = rig
        self.rig_source = rig_source(config, rig)
        self.sup = Supervisor(config.supervisor, dt, rig, config.nominal,
                              config.loop.max_consecutive_overruns)
        self.period = dt  # [s]
        self.core = Period(config, dt, self.sup)
        self.telemetry = TelemetryRing(telemetry_capacity)  # samples, a power of two
        self.capacity = CapacityMonitor(config.supervisor.capacity_warn_s, dt)
        self.loop = FixedRateLoop(config.loop, self._period, self._on_overruns)
        self._queue: collections.deque[Request] = collections.deque()
        self._lock = threading.Lock()  # serialises callers (stream producer, builds)
        self._thread: threading.Thread | None = None
        self._started = False
        self._final: dict | None = None
        self.k = 0  # the period running (or next)
        self.t = 0.0  # its loop time [s]
        # per-period records, reused every period (no allocation on the hot path)
        self._m = Measurement()
        self._cmd = Command()
        self._hold_idx = CONTROLLER_INDEX["hold"]
        self._sim = rig.simulates_physics
        self.plant_us = Histogram()  # the simulated physics' share, kept out of compute_us
        self.commands_applied = 0
        self._wait_at = -1  # lock-step: the period that waits for a request (wait_at)
        self.commands_refused = 0
        self.loop_error: str | None = None

    # ================================================================ lifecycle ====
    def start(self) -> None:
        """rig.open(), loop thread started; returns once the loop runs (state inactive)."""
        if self._started:
            raise ServiceError("already_started", "the service is already running")
        # the loop thread opens the rig after its real-time set-up, right before its first
        # period (FixedRateLoop.run): the driver's null setpoint at open is then followed
        # by the cyclic ones within a period, not after tens of ms of gc.collect
        self._opened = threading.Event()
        self._open_error: str | None = None
        self._thread = threading.Thread(target=self._thread_main, name="ehss-rt-loop", daemon=True)
        self._thread.start()
        while not self._opened.wait(0.1):  # as long as rig.open takes (CANopen: seconds)
            if not self._thread.is_alive():
                raise ServiceError("rig_open", self.loop_error or "the loop thread ended")
        if self._open_error is not None:
            self._thread.join(timeout=5.0)
            raise ServiceError("rig_open", self._open_error)
        self._started = True
        deadline = time.monotonic() + 5.0
        while self.k == 0 and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.001)

    def _open_rig(self) -> None:
        try:
            self.rig.open()
        except BaseException as exc:
            self._open_error = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if self._open_error is None:
                self.sup.transition("start")
            self._opened.set()

    def _thread_main(self) -> None:
        try:
            self.loop.run(before_first=self._open_rig)
        except BaseException as exc:  # the loop itself failed: leave the valve safe
            if self._open_error is not None:
                return  # nothing opened: start() raises it
            self.loop_error = f"{type(exc).__name__}: {exc}"
        finally:
            if self._open_error is None:
                try:
                    self.rig.safe_output()
                except Exception as exc:
                    self.loop_error = self.loop_error or f"safe_output: {exc}"

    def stop(self) -> dict:
        """Valve null, loop joined, rig closed; returns the final statistics."""
        if self._final is not None:
            return self._final
        self.loop.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        try:
            self.rig.safe_output()
        except Exception as exc:
            self.loop_error = self.loop_error or f"safe_output: {exc}"
        try:
            self.rig.close()
        except Exception as exc:
            self.loop_error = self.loop_error or f"close: {exc}"
        self.sup.transition("stop")
        # answer whatever is still queued
        while self._queue:
            req = self._queue.popleft()
            req.error = ServiceError("not_running", "the service stopped")
            req.event.set()
        self._final = {"status": self.status(), "health": self.health()}
        return self._final

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and self.loop.running

    def wait_periods(self, n: int, timeout: float = 10.0) -> bool:
        """Block until the loop has run n more periods (tests, CLI)."""
        target = self.k + n
        deadline = time.monotonic() + timeout
        while self.k < target:
            if not self.running or time.monotonic() > deadline:
                return False
            time.sleep(0.0005)
        return True

    def wait_at(self, k: int) -> None:
        """Lock-step only, before start: period `k` waits (up to WAIT_AT_TIMEOUT_S of wall
        time) for a request and applies it there. An experiment that activates then runs
        on the same periods, so on the same plant noise, whenever its thread gets to
        call (else the period follows the wall clock and the data differ run to run)."""
        if self.loop.cfg.mode != "lockstep" or self._started:
            raise ServiceError("bad_args", "wait_at: a lock-step service, before start")
        self._wait_at = k

    def _wait_for_request(self) -> None:
        deadline = time.monotonic() + WAIT_AT_TIMEOUT_S
        while not self._queue and time.monotonic() < deadline:
            time.sleep(0.0005)

    def wait_keeping_time(self, timeout: float) -> str:
        """Until the loop has kept time over one full timing window since start (an
        activation at start: a cold process's first periods are late); '' then, else why
        not after `timeout` s. Waits by polling plain attributes (loop thread untouched)."""
        tk = self.sup.timing
        deadline = time.monotonic() + timeout
        while True:
            why = tk.refusal()
            if not why and self.k >= tk.window:
                return ""
            if not self.running:
                return "the loop is not running"
            if time.monotonic() > deadline:
                return why or f"the loop ran {self.k} of the {tk.window} periods of a window"
            time.sleep(0.02)

    # ================================================================ commands =====
    def call(self, op: str, args: dict | None = None, timeout: float = 1.0,
             stamps: dict[str, float] | None = None) -> dict:
        """Thread-safe; validation and builds here, the swap on the loop thread.
        `stamps`, if given, gets the perf_counter times the request was queued and
        applied (`queued`, `applied`; ops answered here have neither)."""
        entry = OPS.get(op)
        if entry is None:
            raise ServiceError("unknown_op", f"unknown operation {op!r}; known: {list(OPS)}")
        if args is None:
            args = {}
        if not isinstance(args, dict):
            raise ServiceError("bad_args", f"{op}: args must be a mapping")
        if entry.apply is None:  # a read-out, answered here
            return self.status() if op == "status" else self.health()
        if not self.running:
            raise ServiceError("not_running", "the service loop is not running")
        req = self._enqueue(entry, args)
        waited = req.event.wait(timeout)
        if stamps is not None:
            stamps["queued"], stamps["applied"] = req.t_queued, req.t_applied
        if not waited:
            req.cancelled = True
            if not req.done:
                raise ServiceError("timeout", f"{op}: the loop did not answer within {timeout} s")
        if req.error is not None:
            raise req.error
        return req.result or {}

    def post(self, op: str, args: dict | None = None) -> None:
        """Queue an op the loop applies, without waiting for its answer (a refusal is
        counted in commands_refused): for a caller that must not block a period long,
        e.g. the host link feeding the loop's backup watchdog."""
        entry = OPS.get(op)
        if entry is None or entry.apply is None:
            raise ServiceError("unknown_op", f"post: {op!r} is no op the loop applies")
        if not self.running:
            raise ServiceError("not_running", "the service loop is not running")
        self._enqueue(entry, {} if args is None else args)

    def _enqueue(self, entry: Op, args: dict) -> Request:
        """Prepare on the caller's thread (it may raise: nothing is queued then) and
        queue for the loop's drain."""
        with self._lock:
            prepared = None if entry.prepare is None else entry.prepare(self, args)
            req = Request(entry, args, prepared)
            req.t_queued = time.perf_counter()
            self._queue.append(req)
        return req

    def _drain(self) -> None:
        q = self._queue
        for _ in range(COMMANDS_PER_PERIOD):
            if not q:
                return
            req = q.popleft()
            if req.cancelled:
                continue
            apply = req.op.apply
            assert apply is not None  # only ops with an apply are queued
            req.t_applied = time.perf_counter()
            try:
                req.result = apply(self, req.args, req.prepared)
                self.commands_applied += 1
            except ServiceError as exc:
                req.error = exc
                self.commands_refused += 1
            except Exception as exc:
                req.error = ServiceError("internal", f"{type(exc).__name__}: {exc}")
                self.commands_refused += 1
            req.done = True
            req.event.set()

    # ================================================================ the period ===
    def _on_overruns(self, k: int, n: int) -> None:
        lp = self.loop
        # not active, valve null: counted (health), no fault
        if not self.sup.overrun_run(k, lp.overruns, lp.consecutive_overruns):
            return
        self._trip(
            F_OVERRUNS,
            f"{n} consecutive overruns (max_consecutive_overruns="
            f"{self.config.loop.max_consecutive_overruns}, period "
            f"{self.period * 1e3:g} ms)",
            k,
        )

    def _trip(self, code: int, message: str, k: int) -> None:
        self.sup.trip(code, message, k, self.t, self.core.x_good)

    def _period(self, k: int, t: float, lat_us: float) -> float:
        wake = time.perf_counter()
        self.k = k
        self.t = t
        lp, sup = self.loop, self.sup
        sup.timing.observe(k, lp.overruns, lp.consecutive_overruns, sup.state == ACTIVE)
        try:
            comp = self._pipeline(k, t, wake)
        except Exception as exc:  # nothing raises out of the loop
            self._trip(F_INTERNAL, f"{type(exc).__name__}: {exc}", k)
            comp = (time.perf_counter() - wake) * 1e6
            try:
                self._cmd.u = 0.0
                self._cmd.enable = False
                self.rig.write(self._cmd)
            except Exception:
                self.sup.rig_error()
        try:
            self._publish(t, lat_us, comp)
            if k == self._wait_at:
                self._wait_for_request()
            if self._queue:
                self._drain()
        except Exception as exc:
            self._trip(F_INTERNAL, f"{type(exc).__name__}: {exc}", k)
        self.k = k + 1
        return comp

    def _pipeline(self, k: int, t: float, wake: float) -> float:
        sup, rig, p, m = self.sup, self.rig, self.core, self._m
        # --- read and check
        ok = True
        try:
            m.copy_from(rig.read())
        except Exception as exc:
            ok = False
            self._trip(F_RIG_READ, f"rig.read raised {type(exc).__name__}: {exc}", k)
        if ok:
            code = sup.check(m)
            if code:
                ok = False
                self._trip(code, sup.describe(code, m), k)
        # --- estimate
        if ok:
            p.observe(m)
        else:
            p.lost()
        # --- trips while active (host heartbeat; velocity on a good sample)
        if sup.state == ACTIVE:
            code, msg = sup.check_active(t, p.v_meas if ok else 0.0)
            if code:
                self._trip(code, msg, k)
        code = sup.check_motion(m, ok and sup.state == ACTIVE)  # frozen sensor
        if code and sup.motion is not None:
            self._trip(code, sup.motion.describe(), k)
        # --- reference and control, or the fault's output
        enable = False
        u = 0.0
        state = sup.state
        if state == ACTIVE:
            u = p.control(t)
            if p.slot.ctrl.nonfinite:  # Controller.step returned 0.0 for it: u is finite
                s, r = p.s, p.r
                self._trip(
                    F_CONTROLLER,
                    f"controller {p.slot.name!r} produced a non-finite command "
                    f"(x1={s.x1:.6g}, x2={s.x2:.6g}, x3={s.x3:.6g}, xd={r.xd:.6g})",
                    k,
                )
                state = sup.state
            elif why := sup.diverged(p.slot.ctrl):  # weights blown up
                self._trip(F_DIVERGED, why, k)
                state = sup.state
            else:
                enable = True
                self.capacity.update(t, u, sup.u_max, p.s.x1 - p.r.xd)
        if not enable:
            self.capacity.reset()
        if state == FAULT:
            hold = sup.fault_output(ok, p.s.x1, p.s.x2)
            if hold is not None:
                r = p.r
                r.xd, r.xd1, r.xd2, r.xd3 = sup.x_hold, 0.0, 0.0, 0.0
                u = hold
                enable = True
        # --- limit and write
        cmd = self._cmd
        u = sup.limit(u) if enable else sup.null_command()
        cmd.u = u
        cmd.enable = enable
        cmd.seq = k
        try:
            rig.write(cmd)
        except Exception as exc:
            if sup.state == FAULT:
                sup.rig_error()
            self._trip(F_RIG_WRITE, f"rig.write raised {type(exc).__name__}: {exc}", k)
            cmd.u = sup.null_command()
            cmd.enable = False
        comp = (time.perf_counter() - wake) * 1e6
        if self._sim:
            plant_us = rig.plant_s * 1e6
            self.plant_us.add(plant_us)
            return comp - plant_us
        return comp

    def _publish(self, t: float, lat_us: float, comp_us: float) -> None:
        sup, m, cmd = self.sup, self._m, self._cmd
        state = sup.state
        if cmd.enable:
            ref = self.core.r.xd
            e = m.x - ref
        else:
            ref = m.x
            e = 0.0
        self.telemetry.write(
            t,
            state,
            ref,
            m.x,
            m.p1,
            m.p2,
            cmd.u,
            e,
            self._hold_idx if state == FAULT and sup.holding else self.core.slot.index,
            lat_us,
            comp_us,
            sup.fault_code,
            self.capacity.bits,
        )

    # ================================================================ read-outs ====
    def status(self) -> dict:
        sup = self.sup
        ref, traj = self.core.selector.status(self.t)
        return {
            "state": STATE_NAMES[sup.state],
            "fault": sup.fault_dict(),
            "controller": self.core.slot.name,
            "reference": ref,
            "trajectory": traj,
            "t": self.t,
            "seq": self.telemetry.head,
            "x": self._m.x,
            "u": self._cmd.u,
            "warnings": ["trajectory_exceeds_capacity"] if self.capacity.active else [],
            "rig": self.rig_source,
            "host_watchdog": {
                "timeout_s": sup.hb_timeout or None,
                "last_heartbeat_age_s": (self.t - sup.hb_last) if sup.hb_timeout else None,
            },
        }

    def health(self) -> dict:
        sup, lp = self.sup, self.loop
        stats = lp.stats()
        try:
            rig_stats = self.rig.stats()
        except Exception as exc:
            rig_stats = {"error": str(exc)}
        stream = self.core.selector.stream
        return {
            "loop": stats,
            "overruns": lp.overruns,
            "faults": sup.faults,
            "fault_counts": {FAULT_CODES[i]: n for i, n in enumerate(sup.fault_counts) if n and i},
            "suppressed_faults": sup.suppressed,
            # the latest latched fault, kept past a reset and the stop (status shows a
            # fault only while latched)
            "last_fault": sup.fault_log[-1][1] if sup.fault_log else None,
            "frozen_sensor_check": sup.motion_check,
            "timing": sup.timing.summary(),
            "freshness": sup.freshness(),
            "plant_us": self.plant_us.summary((50.0, 99.0)) if self._sim else None,
            "commands": {"applied": self.commands_applied, "refused": self.commands_refused},
            "rig_errors": sup.rig_errors,
            "capacity": self.capacity.summary(),
            "loop_error": self.loop_error,
            "stream": {"underruns": stream.underruns, "played": stream.played},
            "rig": rig_stats,
            "rig_source": self.rig_source,
            "state": STATE_NAMES[sup.state]
            if self._started or sup.state != UNCONFIGURED
            else "unconfigured",
        }


__all__ = ["OPS", "Service", "ServiceError"]


def rig_source(config: Config, rig: Rig) -> dict:
    """Which rig runs and why: a config without a ``[rig]`` section runs the simulator,
    and says so (start-up line, status, health) rather than silently."""
    given = "rig" in config.model_fields_set
    out: dict = {"backend": config.rig.backend if given else rig.name,
                 "simulated": bool(rig.simulates_physics), "rig_section": given}
    if not given and rig.simulates_physics:
        out["note"] = "no [rig] section in the config: running the simulated rig"
    return out


def check_gain_bounds(config: Config) -> None:
    """ConfigError if a [controller.<law>] gain is outside its measured stability bound
    (controllers/bounds.py) and [controller] measured_gain_bounds is on."""
    if not config.controller.measured_gain_bounds:
        return
    for section in ("pid", "dsc", "nn", "proposed"):
        why = out_of_bounds(section, getattr(config.controller, section).model_dump())
        if why:
            raise ConfigError(f"controller.{section}.{why}")
