"""``CanopenRig``: the Rig backend for a CiA 408 servo valve, a CiA 406 position transducer
and a CiA 404 pressure transducer (entry point ``canopen``).

``open()`` lets the ``canopen`` library bring the axis up (ehss_drivers.canopen_bringup:
NMT, identity, heartbeat times, PDO mapping by SDO, NMT start). From then on the period
runs on the bus directly, with no SDO and no per-frame allocation of ours:

1. ``read()`` drains what arrived since the last period (late TPDOs, heartbeats, EMCY),
   sends the pre-built SYNC (COB-ID 0x080) and waits up to ``response_timeout`` of a
   period for the three synchronous TPDOs (valve status word + spool actual value,
   position value, pressure process values), unpacked by structs compiled from the maps
   the devices hold.
2. ``write()`` packs control word + spool setpoint into the pre-built RPDO; the valve
   applies it at the next SYNC (transmission type 1) or on receipt (255,
   ``rpdo_transmission = "async"``).

Sample times: a synchronous TPDO is sampled at the SYNC (CiA 301), so the Measurement's
``t`` is the SYNC's send time, the nominal sampling instant (a stale period repeats the
last fresh sample with its time, never a new one); each TPDO's arrival after it
is measured (``tpdo_arrival_us`` in stats) and never reaches the velocity estimate. A
TPDO carries no SYNC counter: after a period in which a device's answer did not come,
its next frame may still be that late answer, so that period is not fresh
(``ambiguous_periods``) rather than stamped with the wrong SYNC.

Lifecycle: ``open`` brings the devices from any state to DISABLED (canopen_bringup);
``on_activate`` walks the valve's device state machine up DISABLED -> HOLD -> DEVICE
MODE ACTIVE, one step per confirmed status word; ``on_deactivate`` and ``safe_output``
go down at once (to HOLD or DISABLED, ``fault_reaction``); ``on_reset`` acknowledges a
valve fault by its state's own reset transition (cia.reset_pattern) and restarts nodes
that left NMT operational. The setpoint is effective only in ACTIVE: the valve itself
ignores it elsewhere. The valve's RPDO deadline (0x1400:05, ``rpdo_timeout_ms``) runs
while active only: armed by an SDO download from the cyclic path at ``on_activate``,
disarmed at ``on_deactivate`` (a DISABLED valve's spool is at its fail-safe position
already; a deadline there would only latch a fault after a slow start). ``close`` (a
clean stop) disarms it, applies the final control word DISABLED and waits for the status word to
confirm it (RPDO, then a SYNC when the RPDO is synchronous), then canopen_stop turns the
RPDO deadline off, puts the nodes in NMT pre-operational and reads the valve's final
state (``stats()["stop"]``). A crash of the service leaves the valve to its own RPDO
deadline: FAULT_DISABLED or FAULT_HOLD with EMCY 0x8250, which the next start reports
and clears (``start_fault_clear``).

Freshness: the driver flags each period's sample fresh or not; the supervisor alone
decides how many stale periods are a fault (``max_stale_periods``, the start-up grace).

Faults (``RigError`` once at onset, the loop latches them; the condition also keeps the
sample not fresh while it lasts): rejected frames, a valve fault state in
the status word, an EMCY error (error register not 0: latched until the device sends
0x0000; an EMCY with error register 0 is a warning, shown in stats, never latched), a
heartbeat missing or not "operational", a node's boot-up (it was reset), a state walk
that does not complete.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from typing import Any, ClassVar

import can

from ehss_drivers import cia
from ehss_drivers.bus import open_bus
from ehss_drivers.canopen_bringup import Axis, bring_up
from ehss_drivers.canopen_options import CanopenRigOptions, parse_canopen_options
from ehss_drivers.canopen_sdo import abort_text
from ehss_drivers.canopen_stop import shut_down
from ehss_drivers.conditions import Conditions
from ehss_rt.errors import ServiceError
from ehss_rt.loop import Histogram
from ehss_rt.rig import Command, Measurement, Rig, RigError

# Driver status bits in Measurement.status (0 = all good; the valve's status word is in
# stats()["status_word"])
ST_REJECTS = 0x200
ST_VALVE_FAULT = 0x400
ST_HEARTBEAT = 0x1000
ST_EMCY = 0x2000
ST_NMT = 0x4000

_BIT = {"valve": 1, "position": 2, "pressure": 4, "pressure2": 8}
# the DSM ladder: control word sent -> status word (RMHD) that confirms it
_LADDER = (cia.CW_DISABLED, cia.CW_HOLD, cia.CW_ACTIVE)
_CONFIRM = (cia.SW_DISABLED, cia.SW_HOLD, cia.SW_ACTIVE)
DISABLED, HOLD, ACTIVE = 0, 1, 2


class CanopenRig(Rig):
    name: ClassVar[str] = "canopen"

    def __init__(self, opts: CanopenRigOptions, rate_hz: float = 1000.0) -> None:
        self.opts = opts
        self.rate_hz = rate_hz
        self.period = 1.0 / rate_hz
        self._timeout = (opts.response_timeout_s if opts.response_timeout_s is not None
                         else opts.response_timeout * self.period)
        self._fault_level = HOLD if opts.fault_reaction == "hold" else DISABLED
        # a reset is acknowledged within: the state walk limit, two heartbeats
        self._reset_grace = max(opts.dsm_timeout_s, 2e-3 * opts.heartbeat_producer_ms,
                                10 * self.period)
        self.bus: can.BusABC | None = None
        self.axis: Axis | None = None
        self._meas = Measurement(fresh=False)
        self.rtt_us = Histogram(max_us=20_000.0, bin_us=2.0)
        self.arrival_us = Histogram(max_us=20_000.0, bin_us=2.0)  # TPDO after its SYNC
        self.roles = opts.nodes.roles()
        self._need = sum(_BIT[r] for r in self.roles)
        self.stop_report: dict[str, Any] = {}
        self._reset_state()

    @classmethod
    def from_config(cls, config: Any) -> CanopenRig:
        opts = parse_canopen_options(config.rig.options)
        return cls(opts, rate_hz=float(getattr(config.loop, "rate_hz", 1000.0)))

    def _reset_state(self) -> None:
        self.periods = 0
        self._got = 0
        self._suspect = False
        self._x = self._p1 = self._p2 = 0.0
        self.status_word = 0
        self.spool_actual = 0
        self._level = DISABLED  # control word step now sent
        self._target = DISABLED
        self._walk_t0 = 0.0
        self._reset_edge = 0  # periods left of the reset pattern
        self._reset_cw = cia.reset_pattern(cia.SW_FAULT_DISABLED)
        self._reset_until = 0.0  # on_reset's grace ends (perf_counter), 0 = none
        self._have_sw = False  # a valve status word has arrived since open
        self._rejects: deque[int] = deque(maxlen=self.opts.reject_limit)
        self._outstanding = 0  # roles whose answer to the last SYNC has not come
        self._ambiguous = 0  # roles whose frame this period may answer the last SYNC
        self._closing = 0  # at close: the roles whose answer to the last period is due
        self._owed: dict[int, int] = {}  # timer roles: answers missed and not come since
        self._t_sync = 0.0
        self.warnings: dict[str, str] = {}  # EMCY warnings (error register 0) per role
        self.cond = Conditions()
        self._active = self.cond.active
        self._emcy: dict[str, int] = {}
        self._nmt: dict[str, int] = {}
        now = time.perf_counter()
        self._t0 = now
        self._last_hb = dict.fromkeys(self.roles, now)
        self._next_own_hb = now
        self._hb_grace_until = 0.0
        self._deadline_ms = 0  # the valve's RPDO deadline as last written
        self.last_bus_error = ""
        self.count: dict[str, int] = dict.fromkeys((
            "syncs", "setpoints_tx", "frames_tx", "frames_rx", "fresh_periods",
            "stale_periods", "frames_missing", "late", "own_echo", "unknown_ids",
            "rejected_length", "rejected_repeated", "tx_errors", "error_frames",
            "heartbeats_rx", "emcy_rx", "emcy_warnings", "faults", "dsm_steps",
            "ambiguous_periods", "timer_frames", "final_syncs"), 0)

    # ------------------------------------------------------------------ lifecycle
    def _open_io(self) -> None:
        self._reset_state()
        self.axis = None
        self.bus = open_bus(self.opts)
        try:
            self.axis = bring_up(self.bus, self.opts)
        except RigError:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None
            raise
        self._build_frames(self.axis)
        # a heartbeat sent just before a node took our NMT start still says
        # pre-operational: not a node that left operational
        self._hb_grace_until = time.perf_counter() + 2e-3 * self.opts.heartbeat_producer_ms
        self._drain()
        now = time.perf_counter()
        self._last_hb = dict.fromkeys(self.roles, now)  # grace: one timeout from start
        if self.axis.valve_fault:  # found at start, not cleared by option: said at once
            self.cond.raise_once("valve_fault", self.axis.valve_fault)

    def _build_frames(self, ax: Axis) -> None:
        """Every frame the period sends, built once; write() packs into their data."""
        ids = ax.node_ids
        self._sync = can.Message(arbitration_id=cia.COB_SYNC, data=b"", is_extended_id=False)
        self._rpdo = can.Message(arbitration_id=ax.rpdo.cob_id,
                                 data=bytearray(ax.rpdo.size), is_extended_id=False)
        self._rpdo_pack = ax.rpdo.codec.pack_into
        self._cw_slot = ax.rpdo.slot(cia.OD_CONTROL_WORD)
        self._hb = can.Message(arbitration_id=cia.COB_HEARTBEAT + self.opts.nodes.controller,
                               data=bytes([cia.HB_OPERATIONAL]), is_extended_id=False)
        t = ax.tpdo
        # arbitration id -> (kind, role, unpack_from, expected size)
        self._route: dict[int, tuple[int, str, Any, int]] = {}
        for role in self.roles:
            lay = t[role]
            self._route[lay.cob_id] = (0, role, lay.codec.unpack_from, lay.size)
            self._route[cia.COB_HEARTBEAT + ids[role]] = (1, role, None, 1)
            self._route[cia.COB_EMCY + ids[role]] = (2, role, None, 8)
        self._sdo_tx = cia.COB_SDO_TX + ids["valve"]
        self._route[self._sdo_tx] = (3, "valve", None, 8)
        self._deadline = {ms: can.Message(  # SDO expedited download of 2 bytes, 0x1400:05
            arbitration_id=cia.COB_SDO_RX + ids["valve"], is_extended_id=False,
            data=bytes([0x2B, 0x00, 0x14, 0x05, ms & 0xFF, ms >> 8, 0, 0]))
            for ms in {0, self.opts.rpdo_timeout_ms}}
        self._own = {cia.COB_SYNC, ax.rpdo.cob_id, self._hb.arbitration_id,
                     cia.COB_SDO_RX + ids["valve"]}
        v = t["valve"]
        self._sw_i, self._act_i = v.slot(cia.OD_STATUS_WORD), v.slot(cia.OD_SPOOL_ACTUAL, 1)
        self._pos_i = t["position"].slot(*ax.position_key)
        (r1, k1), (r2, k2) = ax.pressure_keys
        self._p_i = (t[r1].slot(*k1), t[r2].slot(*k2))
        self._p_bit = (_BIT[r1], _BIT[r2])
        self._timer_bits = sum(_BIT[r] for r in ax.timer_roles)
        self._step = ax.position_step_m
        self._pscale = ax.pressure_scale
        self._ref = ax.spool_reference
        self._inc_per_volt = ax.spool_reference / self.opts.u_full_scale

    def _close_io(self) -> None:
        """A clean stop: the final control word DISABLED applied and confirmed, then the
        SDO/NMT part (canopen_stop), then the bus released. Never raises."""
        bus = self.bus
        if bus is None:
            return
        self._target = self._level = DISABLED
        self._reset_edge = 0
        if self.axis is not None:
            try:
                # the last period's missing answers that come now are late, not lost
                self._ambiguous = self._closing = self._outstanding
                # the heartbeat watch off first, while our heartbeat is fresh: what
                # follows (the SDO session) can be descheduled for longer than the watch
                # on a loaded machine; then the deadline, while our RPDOs still come
                watch = self._watch_off()
                self._arm_deadline(0)
                self._final_control_word()
                self.stop_report = shut_down(bus, self.opts, self.axis)
                self.stop_report["steps"][:0] = watch
            except Exception as exc:  # closing must not raise
                self.stop_report = {"error": f"{type(exc).__name__}: {exc}",
                                    "valve_state": self.valve_state}
        with contextlib.suppress(Exception):
            bus.shutdown()

    def _watch_off(self) -> list[str]:
        """0x1016:n = 0 on each device watching our heartbeat, by SDO from here (one
        expedited download each, its answer awaited): the first thing a stop does."""
        assert self.axis is not None and self.bus is not None
        steps = []
        for role, sub in self.axis.watch.items():
            self._own_heartbeat(time.perf_counter())
            nid = self.axis.node_ids[role]
            mux = bytes([0x16, 0x10, sub])
            self._send(can.Message(arbitration_id=cia.COB_SDO_RX + nid, is_extended_id=False,
                                   data=bytes([0x23, *mux, 0, 0, 0, 0])))
            answer = "no answer"
            end = time.perf_counter() + self.opts.sdo_timeout_s
            while (left := end - time.perf_counter()) > 0:
                msg = self.bus.recv(left)
                if msg is None:
                    continue
                if msg.arbitration_id == cia.COB_SDO_TX + nid and msg.data[1:4] == mux:
                    answer = "" if msg.data[0] == 0x60 else "SDO abort " + abort_text(
                        int.from_bytes(msg.data[4:8], "little"))
                    break
                self._handle(msg, True)
            steps.append(f"{role} consumer heartbeat off" + (f": {answer}" if answer else ""))
        return steps

    def _final_control_word(self) -> None:
        """RPDO DISABLED (and a SYNC after it when the RPDO is synchronous: a CiA 301
        device applies it only then) until the status word says DISABLED, a fault state
        (the valve's own), or dsm_timeout_s."""
        assert self.axis is not None and self.bus is not None
        deadline = time.perf_counter() + self.opts.dsm_timeout_s
        while time.perf_counter() < deadline:
            self._own_heartbeat(time.perf_counter())  # devices watch it until shut_down
            self._send_rpdo(0)
            if self.axis.rpdo_sync:
                self._t_sync = time.perf_counter()
                self._send(self._sync)
                self.count["final_syncs"] += 1
            self._got = 0
            end = time.perf_counter() + max(self._timeout, 2 * self.period)
            while not self._got & 1 and (left := end - time.perf_counter()) > 0:
                msg = self.bus.recv(left)
                if msg is not None:
                    self._handle(msg, True)
            sw = self.status_word & cia.STATE_MASK
            if self._got & 1 and (sw == cia.SW_DISABLED or cia.valve_faulted(sw)):
                return

    def _safe_output(self) -> None:
        """The fault reaction: valve to HOLD (its hold setpoint) or DISABLED (fail-safe
        spool position) at once, setpoint 0. Best effort: errors are counted."""
        if self.bus is None or self.axis is None:
            return
        self._target = min(self._target, self._fault_level)
        self._level = min(self._level, self._fault_level)
        self._send_rpdo(0)

    def on_activate(self) -> None:
        """Refused unless the valve reports a ready, bus-controlled state; then the walk
        up starts (one confirmed step per period, in write())."""
        sw = self.status_word
        why = ("no valve status word received yet" if not self._have_sw else
               f"valve in {cia.valve_state(sw)} (status word 0x{sw:04X}): reset first"
               if cia.valve_faulted(sw) else
               f"valve in local mode (status word 0x{sw:04X} bit 4)" if sw & cia.SW_LOCAL
               else "")
        if why:
            raise ServiceError("valve_not_ready", why)
        self._arm_deadline(self.opts.rpdo_timeout_ms)
        self._walk(ACTIVE)

    def _arm_deadline(self, ms: int) -> None:
        if ms == self._deadline_ms or self.bus is None or self.axis is None:
            return
        self._deadline_ms = ms
        self._send(self._deadline[ms])  # its answer (or abort) comes to _handle

    def on_deactivate(self) -> None:
        self._target = self._level = DISABLED  # down transitions are taken at once
        if self.bus is not None and self.axis is not None:
            self._send_rpdo(0)
            self._arm_deadline(0)

    def on_reset(self) -> None:
        """Acknowledge a valve fault (bit 3 rising edge, for two periods), restart nodes
        that left NMT operational; driver conditions clear when the devices say so."""
        self._target = self._level = DISABLED
        if cia.valve_faulted(self.status_word):
            self._reset_cw = cia.reset_pattern(self.status_word)
            self._reset_edge = 2
        if self._emcy or self._nmt or cia.valve_faulted(self.status_word):
            self._reset_until = time.perf_counter() + self._reset_grace
        if self.axis is not None:
            for role in list(self._nmt):
                self._send(can.Message(arbitration_id=cia.COB_NMT, is_extended_id=False,
                                       data=bytes([cia.NMT_START, self.axis.node_ids[role]])))

    def _walk(self, level: int) -> None:
        self._target = level
        self._walk_t0 = time.perf_counter()

    # ------------------------------------------------------------------ per period
    def _read(self) -> Measurement:
        assert self.bus is not None and self.axis is not None  # open (Rig.read guards)
        self.periods += 1
        self._got = 0
        self._suspect = False
        t_sync = time.perf_counter()
        need = self._need
        try:
            self._drain()  # frames of earlier periods: late TPDOs, heartbeats, EMCY
            self._ambiguous = self._outstanding  # still not come: may come in this window
            t_sync = self._t_sync = time.perf_counter()
            self._send(self._sync)
            self.count["syncs"] += 1
            deadline = t_sync + self._timeout
            recv = self.bus.recv
            while self._got != need:
                remaining = deadline - time.perf_counter()
                if remaining <= 0.0:
                    break
                msg = recv(remaining)
                if msg is not None:
                    self._handle(msg, True)
        except Exception as exc:  # a bus fault must never escape as a crash
            self._got = 0
            self.last_bus_error = f"read: {type(exc).__name__}: {exc}"
            self.count["tx_errors"] += 1
        t_done = time.perf_counter()
        self._own_heartbeat(t_done)
        self._fill(t_sync, t_done)
        self._check(t_done)
        self._raise_pending()
        return self._meas

    def _own_heartbeat(self, now: float) -> None:
        if now >= self._next_own_hb:
            self._next_own_hb = now + self.opts.own_heartbeat_s
            self._send(self._hb)

    def _write(self, command: Command) -> None:
        self._step_dsm()
        sp = 0
        u = command.u
        if self._level == ACTIVE and command.enable and math.isfinite(u):
            sp = round(u * self._inc_per_volt)  # NaN never reaches the valve (above)
            ref = self._ref
            sp = ref if sp > ref else -ref if sp < -ref else sp
        self._send_rpdo(sp)
        self._raise_pending()

    def _step_dsm(self) -> None:
        """One step up the ladder per period once the status word confirms the last."""
        lvl, tgt = self._level, self._target
        if lvl < tgt:
            if self.status_word & cia.STATE_MASK == _CONFIRM[lvl]:
                self._level = lvl + 1
                self.count["dsm_steps"] += 1
            elif time.perf_counter() - self._walk_t0 > self.opts.dsm_timeout_s:
                self._target = self._level
                self._queue("valve_state", f"valve did not reach "
                            f"{cia.valve_state(_CONFIRM[tgt])} within "
                            f"{self.opts.dsm_timeout_s} s: status word 0x{self.status_word:04X}"
                            f" ({cia.valve_state(self.status_word)}), control word "
                            f"0x{_LADDER[lvl]:02X}")

    def _send_rpdo(self, setpoint: int) -> None:
        cw = _LADDER[self._level]
        if self._reset_edge:  # the fault state's pattern, then with R: its own transition
            self._reset_edge -= 1
            cw = self._reset_cw[1 - self._reset_edge]
        if self._cw_slot == 0:
            self._rpdo_pack(self._rpdo.data, 0, cw, setpoint)
        else:
            self._rpdo_pack(self._rpdo.data, 0, setpoint, cw)
        self._send(self._rpdo)
        self.count["setpoints_tx"] += 1

    # ------------------------------------------------------------------ frames
    def _drain(self) -> None:
        recv = self.bus.recv  # type: ignore[union-attr]
        while True:
            msg = recv(0.0)
            if msg is None:
                return
            self._handle(msg, False)

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=self._timeout)  # type: ignore[union-attr]
            self.count["frames_tx"] += 1
        except Exception as exc:  # CanError, OSError(ENOBUFS/ENETDOWN), ...
            self.count["tx_errors"] += 1
            self.last_bus_error = f"send 0x{msg.arbitration_id:03X}: {exc}"

    def _handle(self, msg: can.Message, this_period: bool) -> None:
        self.count["frames_rx"] += 1
        if msg.is_error_frame:
            self.count["error_frames"] += 1
            return
        aid = msg.arbitration_id
        route = self._route.get(aid)
        if route is None or msg.is_extended_id or msg.is_remote_frame:
            if aid in self._own:
                self.count["own_echo"] += 1  # udp_multicast hears its own frames
            else:
                self.count["unknown_ids"] += 1  # SDO, NMT, other nodes: not ours
            return
        kind, role, unpack, size = route
        data = msg.data
        if kind == 0:
            if len(data) != size:
                self._reject("length")
            elif not this_period:
                bit = _BIT[role]
                if not bit & self._timer_bits:
                    self.count["late"] += 1  # the answer to an earlier SYNC
                elif self._owed.get(bit):
                    # from a device that also sends on its timer, a frame while answers
                    # are owed: one of them, or a timer frame (they look alike: either
                    # way the frame missing in that period was not lost)
                    self._owed[bit] -= 1
                    self.count["late"] += 1
                else:
                    self.count["timer_frames"] += 1  # sent on its timer between SYNCs
                self._outstanding &= ~bit
            else:
                self._tpdo(role, unpack(data))
        elif kind == 1:
            self._heartbeat(role, data[0] & 0x7F if data else -1)
        elif kind == 2:
            self._emergency(role, data)
        elif len(data) == 8 and data[0] == 0x80 and data[1:4] == b"\x00\x14\x05":
            code = int.from_bytes(data[4:8], "little")
            self._queue("rpdo_deadline", f"valve node {self.axis.node_ids['valve']}: "  # type: ignore[union-attr]
                        f"SDO abort {abort_text(code)} writing 0x1400:05 (RPDO deadline "
                        f"{self._deadline_ms} ms)")

    def _tpdo(self, role: str, v: tuple[Any, ...]) -> None:
        bit = _BIT[role]
        if bit & self._timer_bits and self._owed.get(bit) and not self._got & bit:
            # after missed answers, from a device that also sends on its timer: this
            # frame (a late answer or a timer frame) is one of them, and its next SYNC
            # answer comes in this window too and is kept, so nothing else counts it
            self._owed[bit] -= 1
            self.count["late"] += 1
        elif bit & self._closing & self._ambiguous and not self._got & bit:
            self.count["late"] += 1  # the last period's answer, come while closing
            self._closing &= ~bit
            self._ambiguous &= ~bit
        if self._got & bit:
            if bit & self._timer_bits:  # a timer frame as well: the newest is kept
                self.count["timer_frames"] += 1
            else:
                self._reject("repeated")  # two answers to one SYNC: which one is true?
                self._suspect = True
                return
        self.arrival_us.add((time.perf_counter() - self._t_sync) * 1e6)
        if bit == 1:
            sw = v[self._sw_i]
            if not cia.valve_faulted(sw):
                self._active.discard("valve_fault")
            elif "valve_fault" not in self._active:
                self._active.add("valve_fault")
                self._queue("valve_fault", f"valve reports {cia.valve_state(sw)} "
                            f"(status word 0x{sw:04X})")
            if not sw & cia.SW_LOCAL:
                self._active.discard("valve_local")
            else:  # the valve follows its local control word, not ours
                self.cond.raise_once("valve_local", f"valve in local mode (status word "
                                     f"0x{sw:04X} bit 4, 0x604F): the bus has no control")
            self.status_word = sw
            self._have_sw = True
            self.spool_actual = v[self._act_i]
        elif bit == 2:
            self._x = v[self._pos_i] * self._step
        else:
            b1, b2 = self._p_bit
            if bit == b1:
                self._p1 = v[self._p_i[0]] * self._pscale[0]
            if bit == b2:
                self._p2 = v[self._p_i[1]] * self._pscale[1]
        self._got |= bit

    def _heartbeat(self, role: str, state: int) -> None:
        self.count["heartbeats_rx"] += 1
        self._last_hb[role] = time.perf_counter()
        if state == cia.HB_OPERATIONAL:
            self._nmt.pop(role, None)
            return
        if state == cia.HB_PRE_OPERATIONAL and self._last_hb[role] < self._hb_grace_until:
            return  # sent before our NMT start reached it
        if role not in self._nmt:
            what = "rebooted (boot-up)" if state == cia.HB_BOOTUP else (
                f"left NMT operational: {cia.HB_NAMES.get(state, hex(state))}")
            self._queue(f"nmt_{role}", f"{role} node {self.axis.node_ids[role]} "  # type: ignore[union-attr]
                        f"{what}")
        self._nmt[role] = state

    def _emergency(self, role: str, data: bytes | bytearray) -> None:
        """CiA 301 7.2.7: EMCY 0x0000 = error reset; otherwise the error register says
        what it is: 0 = no error active (a warning: shown, not latched), else latched."""
        self.count["emcy_rx"] += 1
        code = int.from_bytes(data[0:2], "little") if len(data) >= 2 else -1
        reg = data[2] if len(data) > 2 else 0xFF
        if code == cia.EMCY_NO_ERROR:
            self._emcy.pop(role, None)  # the device reset its error
            self.warnings.pop(role, None)
            return
        text = (f"{role} node {self.axis.node_ids[role]} emergency "  # type: ignore[union-attr]
                f"{cia.emcy_text(code & 0xFFFF)} (error register 0x{reg:02X}, "
                f"data {bytes(data[3:8]).hex()})")
        if reg == 0:
            self.count["emcy_warnings"] += 1
            self.warnings[role] = text
            return
        if role not in self._emcy:
            self._queue(f"emcy_{role}", text)
        self._emcy[role] = code

    def _reject(self, reason: str) -> None:
        self.count[f"rejected_{reason}"] += 1
        self._rejects.append(self.periods)

    # ------------------------------------------------------------------ conditions
    def _fill(self, t_sync: float, t_done: float) -> None:
        m = self._meas
        need = self._need
        ambiguous = self._got & self._ambiguous
        self._outstanding = need & ~self._got
        if ambiguous and self._got == need:
            self.count["ambiguous_periods"] += 1
        complete = self._got == need and not self._suspect and not ambiguous
        if complete:
            m.seq = self.periods
            m.x, m.p1, m.p2 = self._x, self._p1, self._p2
            # the devices sampled at the SYNC: the arrival is jitter only. A sample that
            # is not fresh keeps the time of the one it repeats, so a velocity taken across
            # stale periods divides by the time between the real samples
            m.t = t_sync - self._t0
            self.rtt_us.add((t_done - t_sync) * 1e6)
            self.count["fresh_periods"] += 1
        else:
            self.count["stale_periods"] += 1
            self.count["frames_missing"] += bin(need & ~self._got).count("1")
        if owed := self._timer_bits & ~self._got:  # timer roles' answers now owed
            for bit in _BIT.values():
                if bit & owed:
                    self._owed[bit] = self._owed.get(bit, 0) + 1
        status = 0  # any bit set is a fault for the supervisor: only conditions go here
        blocking = False
        # while a reset is being acknowledged (on_reset until the devices confirm, at most
        # reset_grace), the device conditions it clears do not block: their answers lag
        # the reset by a few periods and must not latch the fault again
        device = t_done >= self._reset_until
        sw = self.status_word
        if self._have_sw and device and (cia.valve_faulted(sw) or sw & cia.SW_LOCAL):
            status |= ST_VALVE_FAULT
            blocking = True
        if any(k.startswith("heartbeat_lost_") for k in self._active):
            status |= ST_HEARTBEAT
            blocking = True
        if self._emcy and device:
            status |= ST_EMCY
            blocking = True
        if self._nmt and device:
            status |= ST_NMT
            blocking = True
        if "rejects" in self._active:
            status |= ST_REJECTS
        m.status = status
        m.fresh = complete and not blocking

    def _check(self, now: float) -> None:
        if self._reset_until:
            cleared = not (self._emcy or self._nmt or cia.valve_faulted(self.status_word))
            if cleared:
                self._reset_until = 0.0
            elif now >= self._reset_until:
                self._reset_until = 0.0
                self._queue("reset_refused", f"devices did not clear their faults within "
                            f"{self._reset_grace:.2f} s of the reset: "
                            f"{', '.join(self.conditions())} (valve {self.valve_state})")
        c = self.cond
        c.heartbeats(self._last_hb, now, self.opts.heartbeat_timeout_s)
        c.window("rejects", self._rejects, self.periods, self.opts.reject_window,
                 "frames rejected")

    def _queue(self, code: str, message: str) -> None:
        self.cond.queue(code, message)

    def _raise_pending(self) -> None:
        if self.cond.pending:
            self.count["faults"] += len(self.cond.pending)
            self.cond.raise_pending()

    # ------------------------------------------------------------------ telemetry
    def conditions(self) -> list[str]:
        """The conditions now active (cheap: no histogram summary, unlike stats())."""
        return sorted(
            self._active | {f"emcy_{r}" for r in self._emcy} | {f"nmt_{r}" for r in self._nmt}
        )

    @property
    def valve_state(self) -> str:
        return cia.valve_state(self.status_word)

    def stats(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.count)
        d["periods"] = self.periods
        d["period_rtt_us"] = self.rtt_us.summary((50.0, 99.0))
        d["conditions"] = self.conditions()
        d["valve_state"] = self.valve_state
        d["status_word"] = self.status_word
        d["control_word"] = _LADDER[self._level]
        d["spool_actual_pct"] = 100.0 * self.spool_actual / self._ref if self.axis else 0.0
        d["tpdo_arrival_us"] = self.arrival_us.summary((50.0, 99.0))
        d["bus"] = f"{self.opts.interface}:{self.opts.channel}"
        d["last_bus_error"] = self.last_bus_error
        d["warnings"] = sorted(self.warnings.values())
        if self.axis is not None:
            d["identity"] = self.axis.identity
            d["device_names"] = self.axis.device_names
            d["bringup"] = self.axis.found
            d["rpdo_sync"] = self.axis.rpdo_sync
        if self.stop_report:
            d["stop"] = self.stop_report
        return d
