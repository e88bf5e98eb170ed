"""``CanRig``: the Rig backend over any python-can Bus (entry point ``can``).

One period (CANopen-style synchronous cycle):

1. ``read()`` drains what arrived since the last period (late frames, heartbeats, EMCY),
   sends SYNC with the next rolling counter, and waits up to ``response_timeout`` of a
   period for the sensor frames that carry that counter: they were sampled at SYNC.
2. The loop runs the controller.
3. ``write()`` sends the valve setpoint with the same counter; the valve applies it at
   the next SYNC (synchronous RPDO), so actuation is on the SYNC grid whatever the
   compute jitter was. Measured-to-applied delay: one period.

Freshness: a sample is fresh only when every sensor frame of this period came with this
period's counter, once. Missing, late (an older counter), repeated and out-of-order
frames make the period stale (``Measurement.fresh = False``): the driver reports each
period's freshness, and the supervisor alone decides how many stale periods are a fault
(``max_stale_periods``, the start-up grace). Device conditions are the driver's:
``reject_limit`` rejected frames within ``reject_window`` periods, bus errors, bus-off, a
lost heartbeat and an EMCY from the valve or sensor raise ``RigError`` once, at onset
(the loop latches it as a fault). Persistent conditions also keep the sample
stale and set driver status bits, so a reset while they last faults again. Nothing else
raises out of ``read``/``write``: every bus exception becomes a counted error.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from typing import Any, ClassVar

import can

from ehss_drivers import frames as F
from ehss_drivers.bus import open_bus
from ehss_drivers.conditions import Conditions
from ehss_drivers.options import CanRigOptions, parse_options
from ehss_drivers.packed import PackedFrame
from ehss_rt.loop import Histogram
from ehss_rt.rig import Command, Measurement, Rig

# Driver status bits in Measurement.status (the sensor's own 8 bits sit below).
ST_REJECTS = 0x200
ST_BUS_ERROR = 0x400
ST_BUS_OFF = 0x800
ST_HEARTBEAT_LOST = 0x1000
ST_EMCY = 0x2000
ST_NMT = 0x4000

# SocketCAN error-frame class bits (linux/can/error.h), in the error frame's CAN ID.
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100

_BIT = {F.POSITION: 1, F.PRESSURE: 2, F.FORCE: 4}


class CanRig(Rig):
    name: ClassVar[str] = "can"

    def __init__(self, opts: CanRigOptions, rate_hz: float = 1000.0) -> None:
        self.opts = opts
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        self.codec = F.FrameCodec(opts.nodes.controller, opts.nodes.valve, opts.nodes.sensor)
        self._own_ids = {
            self.codec.sync_id,
            self.codec.setpoint_id,
            self.codec.ids["heartbeat_controller"],
            self.codec.ids["emcy_controller"],
        }
        self._need = _BIT[F.POSITION] | _BIT[F.PRESSURE] | (_BIT[F.FORCE] if opts.use_force else 0)
        self._timeout = (
            opts.response_timeout_s
            if opts.response_timeout_s is not None
            else opts.response_timeout * self.period
        )
        self._pct_per_volt = 100.0 / opts.u_full_scale
        self._build_frames()
        self.bus: can.BusABC | None = None
        self._meas = Measurement(fresh=False)
        self.rtt_us = Histogram(max_us=20_000.0, bin_us=2.0)  # 10k bins: cheap to summarise
        self._reset_state()

    def _build_frames(self) -> None:
        """The period's frames, built once from the DBC (packed.py): SYNC and setpoint
        are packed into in place, sensor frames unpacked by struct, no dicts."""
        c = self.codec
        self._sync = can.Message(arbitration_id=c.sync_id, data=bytearray(1),
                                 is_extended_id=False)
        self._sp = can.Message(arbitration_id=c.setpoint_id,
                               data=bytearray(c.message(F.SETPOINT).length), is_extended_id=False)
        sp = self._sp_frame = PackedFrame(c.message(F.SETPOINT))
        assert sp.names == ("SpoolCommand", "Enable", "SetpointCounter")  # ehss.dbc's order
        self._sp_lo, self._sp_hi = c.signal_range(F.SETPOINT, "SpoolCommand")
        # arbitration id -> (bit, frame, per-signal [lo, hi], counter index, status index)
        self._sensors: dict[int, tuple[int, PackedFrame, tuple[tuple[float, float], ...],
                                       int, int]] = {}
        for kind, bit in _BIT.items():
            fr = PackedFrame(c.message(kind))
            _, counter, status = F._LAYOUT[kind]
            assert counter is not None and status is not None  # sensor frames carry both
            limits = tuple(c.signal_range(kind, n) for n in fr.names)
            self._sensors[c.ids[kind]] = (bit, fr, limits, fr.names.index(counter),
                                          fr.names.index(status))

    @classmethod
    def from_config(cls, config: Any) -> CanRig:
        opts = parse_options(config.rig.options)
        return cls(opts, rate_hz=float(getattr(config.loop, "rate_hz", 1000.0)))

    def _reset_state(self) -> None:
        self.counter = 0  # rolling SYNC counter of the current period
        self.periods = 0
        self._got = 0
        self._prev_got = 0
        self._deadline_wall = 0.0  # this period's response deadline on time.time()
        self._cut_wall = math.inf  # answers received after this are late (time.time())
        self._prev_deadline_wall = 0.0
        self._suspect = False
        self._x = self._p1 = self._p2 = 0.0
        self._force = math.nan
        self._sensor_status = 0
        self.last_missing = 0  # the frames (bits) the last stale period lacked
        self._rejects: deque[int] = deque(maxlen=self.opts.reject_limit)
        self._bus_errors: deque[int] = deque(maxlen=self.opts.bus_error_limit)
        self.cond = Conditions()
        self._active = self.cond.active  # persistent conditions (edge-raised once)
        self._emcy: dict[str, int] = {}
        self._nmt: dict[str, int] = {}
        self._bus_off = False
        now = time.perf_counter()
        self._t0 = now
        self._last_hb = {"valve": now, "sensor": now}
        self._next_own_hb = now
        self.last_bus_error = ""
        self.count: dict[str, int] = {
            "syncs": 0,
            "setpoints_tx": 0,
            "frames_tx": 0,
            "frames_rx": 0,
            "fresh_periods": 0,
            "stale_periods": 0,
            "frames_missing": 0,
            "late": 0,
            "late_read": 0,
            "own_echo": 0,
            "unknown_ids": 0,
            "rejected_length": 0,
            "rejected_decode": 0,
            "rejected_range": 0,
            "rejected_counter": 0,
            "rejected_repeated": 0,
            "tx_errors": 0,
            "error_frames": 0,
            "bus_off": 0,
            "heartbeats_rx": 0,
            "emcy_rx": 0,
            "faults": 0,
        }

    # ------------------------------------------------------------------ lifecycle
    def _open_io(self) -> None:
        self._reset_state()
        self.bus = open_bus(self.opts)
        self._send(self.codec.heartbeat("controller", F.NMT_BOOTUP))
        self._send(self.codec.setpoint(0.0, False, 0))  # valve at null before anything
        self._drain()
        now = time.perf_counter()
        self._last_hb = {"valve": now, "sensor": now}  # grace: one timeout from open

    def _close_io(self) -> None:
        bus = self.bus
        if bus is None:
            return
        self._send(self.codec.heartbeat("controller", F.NMT_STOPPED))
        with contextlib.suppress(Exception):  # closing must not raise
            bus.shutdown()

    def _safe_output(self) -> None:
        """Null setpoint, enable off; best effort (errors are counted, never raised)."""
        if self.bus is not None:
            self._send(self.codec.setpoint(0.0, False, self.counter))
            self.count["setpoints_tx"] += 1

    # ------------------------------------------------------------------ per period
    def _read(self) -> Measurement:
        assert self.bus is not None  # open (Rig.read guards)
        self._prev_got = self._got if not self._suspect else 0
        self._prev_deadline_wall = self._deadline_wall
        self.counter = (self.counter + 1) % F.COUNTER_MODULO
        self.periods += 1
        t_sync = time.perf_counter()
        self._got = 0
        self._suspect = False
        self._sensor_status = 0
        try:
            self._drain()  # frames of earlier periods: late, repeated, heartbeats, EMCY
            t_sync = time.perf_counter()
            sync = self._sync
            sync.data[0] = self.counter  # < COUNTER_MODULO = 256
            self._send(sync)
            self.count["syncs"] += 1
            deadline = t_sync + self._timeout
            self._deadline_wall = time.time() + self._timeout  # receive stamps' clock
            recv = self.bus.recv
            while self._got != self._need:
                remaining = deadline - time.perf_counter()
                if remaining <= 0.0:
                    self._received_in_time(recv)
                    break
                msg = recv(remaining)
                if msg is not None:
                    self._handle(msg)
        except Exception as exc:  # a bus fault must never escape as a crash
            self._got = 0
            self._bus_error(f"read: {type(exc).__name__}: {exc}")
        t_done = time.perf_counter()
        self._own_heartbeat(t_done)
        self._fill(t_sync, t_done)
        self._check_conditions(t_done)
        self._raise_pending()
        return self._meas

    def _received_in_time(self, recv: Any) -> None:
        """Past the response deadline (this process was late getting here): answers
        already waiting in the socket that were received in time, by their receive
        stamps, still count; the rest stays for the next period (late)."""
        self._cut_wall = self._deadline_wall
        try:
            while self._got != self._need:
                msg = recv(0.0)
                if msg is None:
                    return
                self._handle(msg)
        finally:
            self._cut_wall = math.inf

    def _raise_pending(self) -> None:
        """One RigError for everything that started this period (the first code leads)."""
        if self.cond.pending:
            self.count["faults"] += len(self.cond.pending)
            self.cond.raise_pending()

    def _write(self, command: Command) -> None:
        u = command.u
        msg = self._sp
        if command.enable and math.isfinite(u):  # NaN never reaches the valve
            pct = u * self._pct_per_volt  # clamped to the DBC's range, as codec.setpoint
            pct = self._sp_lo if pct < self._sp_lo else (self._sp_hi if pct > self._sp_hi else pct)
            self._sp_frame.pack_into(msg.data, self._sp_frame.raw(0, pct), 1, self.counter)
        else:
            self._sp_frame.pack_into(msg.data, 0, 0, self.counter)
        self._send(msg)
        self.count["setpoints_tx"] += 1
        self._raise_pending()

    # ------------------------------------------------------------------ internals
    def _fill(self, t_sync: float, t_done: float) -> None:
        m = self._meas
        m.t = t_sync - self._t0
        complete = self._got == self._need and not self._suspect
        if complete:
            m.seq = self.periods  # a stale period keeps the last sample's seq
            m.x, m.p1, m.p2 = self._x, self._p1, self._p2
            m.force = self._force if self.opts.use_force else math.nan
            self.rtt_us.add((t_done - t_sync) * 1e6)
            self.count["fresh_periods"] += 1
        else:
            self.count["stale_periods"] += 1
            missing = self._need & ~self._got
            self.count["frames_missing"] += bin(missing).count("1")
            self.last_missing = missing  # 0: a repeated/suspect frame
        status = self._sensor_status
        blocking = False
        if self._bus_off:
            status |= ST_BUS_OFF
            blocking = True
        if any(k.startswith("heartbeat_lost") for k in self._active):
            status |= ST_HEARTBEAT_LOST
            blocking = True
        if self._emcy:
            status |= ST_EMCY
            blocking = True
        if self._nmt:
            status |= ST_NMT
            blocking = True
        if "rejects" in self._active:
            status |= ST_REJECTS
        if "bus_error" in self._active:
            status |= ST_BUS_ERROR
        m.status = status
        m.fresh = complete and not blocking

    def _missing_names(self, missing: int) -> str:
        names = [k for k, b in _BIT.items() if missing & b]
        return ", ".join(names) if names else "none (repeated/suspect frame)"

    def _check_conditions(self, now: float) -> None:
        c, k, w = self.cond, self.periods, self.opts.reject_window
        c.heartbeats(self._last_hb, now, self.opts.heartbeat_timeout_s)
        c.window("rejects", self._rejects, k, w, "frames rejected", self._reject_summary)
        c.window("bus_error", self._bus_errors, k, w, "bus errors")

    def _reject_summary(self) -> str:
        return ", ".join(
            f"{k[9:]} {v}" for k, v in self.count.items() if k.startswith("rejected_") and v
        )

    def _queue(self, code: str, message: str) -> None:
        self.cond.queue(code, message)

    def _drain(self) -> None:
        bus = self.bus
        if bus is None:  # not open: nothing to drain
            return
        recv = bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            self._handle(msg)

    def _send(self, msg: can.Message) -> None:
        bus = self.bus
        if bus is None:  # not open: nothing is sent
            return
        try:
            bus.send(msg, timeout=self._timeout)
            self.count["frames_tx"] += 1
        except Exception as exc:  # CanError, OSError(ENOBUFS/ENETDOWN), ...
            self.count["tx_errors"] += 1
            self._bus_error(f"send 0x{msg.arbitration_id:03X}: {exc}")

    def _bus_error(self, detail: str) -> None:
        self._bus_errors.append(self.periods)
        self.last_bus_error = detail

    def _own_heartbeat(self, now: float) -> None:
        if now >= self._next_own_hb:
            self._next_own_hb = now + self.opts.heartbeat_period_s
            self._send(self.codec.heartbeat("controller", F.NMT_OPERATIONAL))

    def _reject(self, reason: str) -> None:
        self.count[f"rejected_{reason}"] += 1
        self._rejects.append(self.periods)

    def _handle(self, msg: can.Message) -> None:
        self.count["frames_rx"] += 1
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        if msg.arbitration_id in self._own_ids and not msg.is_extended_id:
            self.count["own_echo"] += 1  # udp_multicast hears its own frames
            return
        sensor = self._sensors.get(msg.arbitration_id)
        if sensor is not None and not (msg.is_extended_id or msg.is_remote_frame):
            self._sensor_frame(msg, *sensor)
            return
        try:
            d = self.codec.decode(msg)
        except F.FrameError as exc:
            self._reject(exc.reason)  # the period's own frame may still come and be used
            return
        if d is None:
            self.count["unknown_ids"] += 1
            return
        kind = d.kind
        if kind == F.HEARTBEAT:
            self._heartbeat(d)
        elif kind == F.EMCY:
            self._emergency(d)
        # a SYNC or setpoint from another master would land here: ignored (own IDs above)

    def _sensor_frame(self, msg: can.Message, bit: int, fr: PackedFrame,
                      limits: tuple[tuple[float, float], ...], ci: int, si: int) -> None:
        """A sensor frame, checked as FrameCodec.decode checks it (length, DBC range)."""
        data = msg.data
        if msg.dlc != fr.length or len(data) != fr.length:
            self._reject("length")
            return
        v = fr.unpack(data)
        for val, (lo, hi) in zip(v, limits, strict=True):
            if not (lo <= val <= hi):
                self._reject("range")
                return
        c = v[ci]
        if c != self.counter:
            age = (self.counter - c) % F.COUNTER_MODULO
            if age == 1 and self._prev_got & bit:
                self._reject("repeated")  # a second answer to the SYNC already served
            elif 0 < age <= self.opts.late_window:
                self.count["late"] += 1  # answer to an earlier SYNC: this period stays stale
                if age == 1 and 0.0 < msg.timestamp <= self._prev_deadline_wall:
                    # received within its period's response window, read even after the
                    # last in-time check: this process was late, not the device
                    self.count["late_read"] += 1
            else:
                self._reject("counter")  # a counter we never sent recently: out of order
            return
        if not msg.timestamp <= self._cut_wall:  # received after the response window
            self.count["late"] += 1
            return
        if self._got & bit:
            self._reject("repeated")  # two answers to one SYNC: which one is true?
            self._suspect = True
            return
        if bit == 1:  # Position [mm]
            self._x = v[0] * 1e-3
        elif bit == 2:  # P1, P2 [MPa]
            self._p1 = v[0] * 1e6
            self._p2 = v[1] * 1e6
        else:  # Force [N]
            self._force = v[0]
        self._sensor_status |= int(v[si])
        self._got |= bit

    def _heartbeat(self, d: F.Decoded) -> None:
        if d.role == "controller":
            return
        self.count["heartbeats_rx"] += 1
        self._last_hb[d.role] = time.perf_counter()
        state = int(d.values["NmtState"])
        if state == F.NMT_STOPPED:
            if d.role not in self._nmt:
                self._queue(f"nmt_{d.role}", f"{d.role} node reports NMT state stopped")
            self._nmt[d.role] = state
        else:
            self._nmt.pop(d.role, None)

    def _emergency(self, d: F.Decoded) -> None:
        if d.role == "controller":
            return
        self.count["emcy_rx"] += 1
        code = int(d.values["ErrorCode"])
        if code == F.EMCY_NO_ERROR:
            self._emcy.pop(d.role, None)  # the node reset its error
            return
        if d.role not in self._emcy:
            self._queue(f"emcy_{d.role}", f"{d.role} node emergency 0x{code:04X} "
                        f"(register 0x{int(d.values['ErrorRegister']):02X})")
        self._emcy[d.role] = code

    def _error_frame(self, msg: can.Message) -> None:
        self.count["error_frames"] += 1
        err = msg.arbitration_id
        if err & CAN_ERR_BUSOFF:
            self.count["bus_off"] += 1
            if not self._bus_off:
                self._queue("bus_off", "CAN controller is bus-off")
            self._bus_off = True
        elif err & CAN_ERR_RESTARTED:
            self._bus_off = False
        else:
            self._bus_error(f"error frame 0x{err:08X}")

    # ------------------------------------------------------------------ telemetry
    def stats(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.count)
        d["periods"] = self.periods
        d["period_rtt_us"] = self.rtt_us.summary((50.0, 99.0))
        d["conditions"] = sorted(self._active | {f"emcy_{r}" for r in self._emcy})
        d["last_missing"] = (self._missing_names(self.last_missing)  # last stale period's
                             if self.count["stale_periods"] else "")
        d["bus"] = f"{self.opts.interface}:{self.opts.channel}"
        d["last_bus_error"] = self.last_bus_error
        return d
