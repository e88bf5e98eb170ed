"""The CAN rig emulator: the simulated plant behind the axis' CAN frames, in its own
process (``ehss-rt rig-emulator --config FILE``).

It plays the valve node and the sensor node of a real rig:

- on SYNC it integrates the plant up to now (real time) or by one loop period (lockstep),
  samples the sensors, answers with the sensor frames carrying the SYNC counter, and then
  applies the newest setpoint (synchronous RPDO: applied at SYNC);
- it sends a heartbeat per node every ``heartbeat_period_s``;
- like a CANopen valve's RPDO event timer, when no setpoint arrives for ``rx_timeout_s``
  it drives the spool to its fail-safe input ``failsafe_u``, sends EMCY 0x8250 and flags
  the sensor status; a setpoint with Enable = 0 re-arms it (EMCY 0x0000), so a controller
  that comes back cannot move the spool before it has disabled it once.

This module does not import the driver: the frame codec (``ehss_drivers.frames``) is
handed in by the composition root, so the frames are still described once, in the DBC.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any, Literal, Protocol

import can
from pydantic import BaseModel, ConfigDict, Field

from ehss_rt.rig import Measurement
from ehss_sim.emulator_faults import EmulatorFaults, FaultInjector
from ehss_sim.plant import Plant

# Codes shared with the DBC (ehss.dbc comments); the codec carries the layouts.
NMT_BOOTUP, NMT_OPERATIONAL = 0, 5
EMCY_NO_ERROR, EMCY_RPDO_TIMEOUT = 0x0000, 0x8250
STATUS_VALVE_FAILSAFE = 0x04


class Codec(Protocol):
    """What the emulator needs of ``ehss_drivers.frames.FrameCodec``."""

    sync_id: int
    setpoint_id: int

    def decode(self, msg: can.Message) -> Any: ...
    def position(self, x_m: float, counter: int, status: int = 0) -> can.Message: ...
    def pressure(self, p1: float, p2: float, counter: int, status: int = 0) -> can.Message: ...
    def force(self, force_n: float, counter: int, status: int = 0) -> can.Message: ...
    def heartbeat(self, role: str, state: int = 5) -> can.Message: ...
    def emcy(self, role: str, code: int, register: int = 0, detail: int = 0) -> can.Message: ...


class EmulatorOptions(BaseModel):
    """``[rig.options.emulator]``."""

    model_config = ConfigDict(extra="forbid")

    y0: float = Field(0.0, description="initial piston position [m]")
    rx_timeout_s: float | None = Field(
        None, gt=0.0, description="no setpoint for this long: spool to fail-safe [s]; "
        "default max(0.05 s, 10 loop periods)"
    )
    failsafe_u: float = Field(0.0, description="valve input in fail-safe [V] (0 = null)")
    heartbeat_period_s: float = Field(0.1, gt=0.0, description="heartbeat period per node [s]")
    time: Literal["realtime", "lockstep"] = Field(
        "realtime",
        description="realtime: the plant follows the wall clock between SYNCs; lockstep: "
        "it advances exactly one loop period per SYNC",
    )
    max_step_s: float = Field(1e-3, gt=0.0, le=0.01, description="longest plant.step [s]")
    seed: int = Field(0, ge=0, description="plant (sensor noise) seed")
    sched_fifo: int = Field(0, ge=0, le=99, description="SCHED_FIFO priority, 0 = off")
    faults: EmulatorFaults = Field(default_factory=EmulatorFaults)


class CanEmulator:
    def __init__(
        self,
        bus: can.BusABC,
        codec: Codec,
        plant: Plant,
        options: EmulatorOptions,
        period: float,
        use_force: bool = False,
        u_full_scale: float = 10.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.bus = bus
        self.codec = codec
        self.plant = plant
        self.opts = options
        self.period = period
        self.use_force = use_force
        self.volt_per_pct = u_full_scale / 100.0
        self.clock = clock
        self.inject = FaultInjector(options.faults)
        self.heartbeats_stopped_on_demand = False  # stop_heartbeats_now()
        self.rx_timeout = (
            options.rx_timeout_s if options.rx_timeout_s is not None else max(0.05, 10 * period)
        )
        self.meas = Measurement()
        self.u_applied = 0.0  # valve input now acting on the plant [V]
        self.u_pending = 0.0  # newest setpoint, applied at the next SYNC
        self.enable_pending = False
        self.armed = False  # the receive timeout runs once the SYNC cycle has started
        self.failsafe = False
        self.syncs_since_setpoint = 0  # lock-step: the receive timeout counts SYNCs
        self._running = False
        self.count: dict[str, int] = {
            "syncs": 0,
            "setpoints": 0,
            "frames_tx": 0,
            "tx_errors": 0,
            "dropped": 0,
            "rejected": 0,
            "setpoint_counter_mismatch": 0,
            "failsafe_events": 0,
        }
        self.last_sync_counter = -1
        # SYNC receipt (kernel timestamp) -> this process reading it: how long the
        # emulator itself was away (descheduled, busy); a device has no such lag
        self.sync_lag_max = 0.0  # [s]
        self.syncs_lagged = 0  # read a period or more after receipt
        self.heartbeat_period = options.heartbeat_period_s  # a subclass may follow its OD
        plant.reset(options.y0)

    # ------------------------------------------------------------------ run
    def stop(self) -> None:
        self._running = False

    def stop_heartbeats_now(self) -> None:
        """Stop sending heartbeats from now on (the rig-emulator's SIGUSR2): a test
        injects the loss when it is ready for it, not at a time fixed at start."""
        self.heartbeats_stopped_on_demand = True

    def run(self, seconds: float | None = None) -> None:
        """Serve the bus until stop(), `seconds` or an injected death."""
        clock = self.clock
        self.t_start = now = clock()
        self.t_plant = now
        self.last_setpoint_t = now
        self.next_hb = now
        self._running = True
        self._heartbeats(now, NMT_BOOTUP)
        end = math.inf if seconds is None else now + seconds
        recv = self.bus.recv
        while self._running:
            now = clock()
            if now >= end:
                break
            elapsed = now - self.t_start
            if self.inject.should_die(elapsed):
                os._exit(17)  # a crash: no null setpoint, no goodbye heartbeat
            if now >= self.next_hb:
                self.next_hb = now + self.heartbeat_period
                if not (self.heartbeats_stopped_on_demand
                        or self.inject.heartbeat_stopped(elapsed)):
                    self._heartbeats(now, NMT_OPERATIONAL)
            wait = min(self.next_hb - now, 0.01, end - now)
            if self.armed and not self.failsafe:
                wait = min(wait, self.last_setpoint_t + self.rx_timeout - now)
            try:
                msg = recv(max(wait, 0.0))
            except can.CanError:
                self.count["rejected"] += 1
                continue
            if msg is not None:
                self._handle(msg, clock())
                continue
            # nothing queued: only now is a missing setpoint really missing (after a stall
            # of this process the setpoints wait in the socket and must be read first)
            now = clock()
            self._check_rx_timeout(now)
            if self.opts.time == "realtime":
                self._advance(now)  # idle: the plant keeps moving in real time

    # ------------------------------------------------------------------ frames
    def _handle(self, msg: can.Message, now: float) -> None:
        aid = msg.arbitration_id
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return  # a remote frame on the SYNC ID has no counter (bench fuzz found it)
        if aid == self.codec.sync_id:
            self._note_sync_lag(msg, now)
            # frames arrive in order: the setpoints sent before this SYNC are already read
            self.syncs_since_setpoint += 1
            self._check_rx_timeout(now)
            self._on_sync(msg, now)
        elif aid == self.codec.setpoint_id:
            self._on_setpoint(msg, now)
        # everything else (our own frames echoed, heartbeats) is not the valve's business

    @staticmethod
    def _on_wire(msg: can.Message, now: float) -> float:
        """When `msg` was received, on this process' clock: its receive timestamp (kernel,
        wall clock) says how long ago; a device's own timing, not this process' lag."""
        lag = min(max(time.time() - msg.timestamp, 0.0), 1.0) if msg.timestamp else 0.0
        return now - lag

    def _note_sync_lag(self, msg: can.Message, now: float) -> None:
        lag = now - self._on_wire(msg, now)
        if lag > self.sync_lag_max:
            self.sync_lag_max = lag
        if lag >= self.period:
            self.syncs_lagged += 1

    def _on_sync(self, msg: can.Message, now: float) -> None:
        try:
            d = self.codec.decode(msg)
        except Exception:  # a bad SYNC is ignored, as a real node would
            self.count["rejected"] += 1
            return
        c = int(d.values["SyncCounter"])
        self.count["syncs"] += 1
        self.last_sync_counter = c
        self._advance(now)
        m = self.meas
        self.plant.measure(m)
        elapsed = now - self.t_start
        inj = self.inject
        x = inj.freeze("position", m.x, elapsed)
        p1 = inj.freeze("p1", m.p1, elapsed)
        p2 = inj.freeze("p2", m.p2, elapsed)
        status = STATUS_VALVE_FAILSAFE if self.failsafe else 0
        delay = inj.delay(elapsed)
        if delay:
            time.sleep(delay)
        self._send(self.codec.position(x, c, status), elapsed)
        self._send(self.codec.pressure(p1, p2, c, status), elapsed)
        if self.use_force:
            f = m.force if math.isfinite(m.force) else 0.0
            self._send(self.codec.force(inj.freeze("force", f, elapsed), c, status), elapsed)
        # synchronous RPDO: the newest setpoint acts from this SYNC on
        if self.failsafe:
            self.u_applied = self.opts.failsafe_u
        else:
            self.u_applied = self.u_pending if self.enable_pending else 0.0
        self.u_applied = inj.stuck(self.u_applied, elapsed)  # a stuck spool ignores both

    def _on_setpoint(self, msg: can.Message, now: float) -> None:
        try:
            d = self.codec.decode(msg)
        except Exception:  # wrong length / out of range: a valve keeps its last setpoint
            self.count["rejected"] += 1
            return
        v = d.values
        self.count["setpoints"] += 1
        if int(v["SetpointCounter"]) != self.last_sync_counter:
            self.count["setpoint_counter_mismatch"] += 1
        enable = bool(v["Enable"])
        self.last_setpoint_t = now
        self.syncs_since_setpoint = 0
        # the timer runs once the synchronous cycle is on (a setpoint after a SYNC): the
        # null setpoint a master writes while it opens the bus does not start it
        self.armed = self.armed or self.last_sync_counter >= 0
        if self.failsafe:
            if enable:
                return  # stays in fail-safe until disabled once
            self.failsafe = False
            self._send(self.codec.emcy("valve", EMCY_NO_ERROR), now - self.t_start)
        self.u_pending = float(v["SpoolCommand"]) * self.volt_per_pct
        self.enable_pending = enable

    def _check_rx_timeout(self, now: float) -> None:
        if not self.armed or self.failsafe:
            return
        if self.opts.time == "lockstep":
            # lock-step time is the SYNCs', not the wall clock's: a stall of the master's
            # process is no missing setpoint, and the plant moves only at a SYNC
            if self.syncs_since_setpoint * self.period <= self.rx_timeout:
                return
        else:
            if now - self.last_setpoint_t <= self.rx_timeout:
                return
            self._advance(now)  # the old input acted up to the timeout
        self.failsafe = True
        self.u_applied = self.opts.failsafe_u
        self.enable_pending = False
        self.count["failsafe_events"] += 1
        self._send(self.codec.emcy("valve", EMCY_RPDO_TIMEOUT, 0x11), now - self.t_start)

    # ------------------------------------------------------------------ plant
    def _advance(self, now: float) -> None:
        """Integrate the plant with the applied input up to `now` (or one period), in
        steps of at most max_step_s: one 50 ms RK4 step (lock-step at 20 Hz) is beyond
        its stability limit for the plant's 74.8 rad/s and makes motion that is not."""
        dt = self.period if self.opts.time == "lockstep" else now - self.t_plant
        h = self.opts.max_step_s
        step, u = self.plant.step, self.u_applied
        while dt > 1e-9:
            s = h if dt > h else dt
            step(u, s)
            dt -= s
        self.t_plant = now

    def _heartbeats(self, now: float, state: int) -> None:
        elapsed = now - self.t_start
        self._send(self.codec.heartbeat("valve", state), elapsed)
        self._send(self.codec.heartbeat("sensor", state), elapsed)

    def _send(self, msg: can.Message, elapsed: float) -> None:
        if self.inject.drop(elapsed):
            self.count["dropped"] += 1
            return
        try:
            self.bus.send(msg, timeout=0.01)
            self.count["frames_tx"] += 1
        except (can.CanError, OSError):
            self.count["tx_errors"] += 1

    def stats(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.count)
        d["failsafe"] = self.failsafe
        d["sync_lag_max_ms"] = round(self.sync_lag_max * 1e3, 3)
        d["syncs_lagged_a_period"] = self.syncs_lagged
        d["plant"] = {"t": self.plant.t, "y": self.plant.y, "u": self.u_applied}
        return d
