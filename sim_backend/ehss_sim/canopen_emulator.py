"""The CANopen rig emulator (``ehss-rt rig-emulator --profile canopen``): the simulated
plant behind a CiA 408 valve, a CiA 406 position transducer and a CiA 404 two-channel
pressure transducer, each a ``canopen.LocalNode`` built from the same EDS files the driver
reads. The library's SDO server answers the master's SDO requests (identity, heartbeat
time, PDO mapping: what the master writes lands in the node's object dictionary); this
module plays what a device's firmware does around it:

- NMT: start / stop / pre-operational / reset node / reset communication, with the boot-up
  message a reset ends with (the library's NMT slave does not send one on a command) and
  the object dictionary back to the EDS defaults;
- heartbeats per node at its producer time 0x1017, with its NMT state;
- on SYNC (synchronous TPDOs, transmission type 1): integrate the plant up to now, sample,
  send each operational node's TPDO1 packed by the map the master configured, then apply
  the valve's newest RPDO (control word + spool setpoint take effect at SYNC);
- the valve's device state machine (control word RMHD -> INIT / DISABLED / HOLD /
  ACTIVE, the setpoint effective only in ACTIVE, the hold setpoint 0x6314 in HOLD, the
  fail-safe input in DISABLED), its fault states (RPDO deadline 0x1400:05 exceeded: EMCY
  0x8250 and FAULT_DISABLED; an injected device fault: EMCY 0xFF00), fault reset by the
  rising edge of control word bit 3 (then EMCY 0x0000);
- the existing fault injection (drop, delay, freeze, stopped heartbeats, death) plus
  ``wrong_identity``, ``refuse_mapping`` and ``valve_fault_after_s``.

The run loop, plant integration and frame dropping are CanEmulator's (subclassed).
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from typing import Any, Literal

import can
import canopen
from canopen.sdo import SdoAbortedError
from ehss_drivers import cia
from pydantic import Field

from ehss_sim.can_emulator import CanEmulator, EmulatorOptions
from ehss_sim.plant import Plant

Role = Literal["valve", "position", "pressure"]
ROLES: tuple[Role, ...] = ("valve", "position", "pressure")
ABORT_NOT_MAPPABLE = 0x06040041
_PARAMS = {
    "valve": [(cia.OD_SPOOL_HOLD_SETPOINT, 1)],
    "position": [(cia.OD_POSITION_STEP, 1)],
    "pressure": [(cia.OD_AI_DECIMALS, 1), (cia.OD_AI_DECIMALS, 2)],
}


class CanopenEmulatorOptions(EmulatorOptions):
    """``[rig.options.emulator]`` for the canopen profile."""

    wrong_identity: list[Role] = Field(
        default_factory=list, description="these nodes answer 0x1018:02 with a wrong product code"
    )
    refuse_mapping: list[Role] = Field(
        default_factory=list, description="these nodes abort (0x06040041) PDO mapping writes"
    )
    valve_fault_after_s: float | None = Field(
        None, ge=0.0, description="the valve detects a device fault after this long [s]"
    )


class _Net(canopen.Network):
    """The emulator's Network: no periodic tasks (heartbeats are sent by the loop, so the
    fault injection can stop them and no CAN_BCM socket is needed on SocketCAN)."""

    def send_periodic(self, *args: Any, **kwargs: Any) -> Any:
        return _NoTask()


class _NoTask:
    def stop(self) -> None: ...
    def update(self, data: bytes) -> None: ...


class Device:
    """One emulated node: the library's LocalNode plus NMT state and its TPDO layout."""

    def __init__(self, role: str, node: canopen.LocalNode) -> None:
        self.role, self.node = role, node
        self.id: int = int(node.id or 0)
        self.nmt = cia.HB_PRE_OPERATIONAL
        self.tpdo: cia.PdoLayout | None = None
        self.rpdo: cia.PdoLayout | None = None
        self.order: list[tuple[int, int]] = []  # TPDO1 fields in packing order
        self.rpdo_slots = (0, 1)  # valve RPDO1: control word, spool setpoint
        self.hb_ms = int(self.od(cia.OD_HEARTBEAT_PRODUCER))  # 0x1017, kept by the writer
        self.params: dict[tuple[int, int], int] = {}  # parameters the SYNC path reads

    def od(self, index: int, sub: int = 0) -> Any:
        obj: Any = self.node.sdo[index]
        return (obj if sub == 0 and not hasattr(obj, "__getitem__") else obj[sub]).raw

    def start(self) -> None:
        """NMT operational: the PDO configuration the master wrote becomes the one used."""
        self.node.tpdo.read()  # the library reads the local object dictionary
        self.tpdo = cia.layout_of(self.node.tpdo[1]) if self.node.tpdo[1].enabled else None
        self.order = sorted(self.tpdo.fields, key=self.tpdo.fields.__getitem__) \
            if self.tpdo else []
        if self.role == "valve":
            self.node.rpdo.read()
            self.rpdo = cia.layout_of(self.node.rpdo[1]) if self.node.rpdo[1].enabled else None
            if self.rpdo is not None:
                try:  # a map without control word and setpoint: the valve cannot run it
                    self.rpdo_slots = (self.rpdo.slot(cia.OD_CONTROL_WORD),
                                       self.rpdo.slot(cia.OD_SPOOL_SETPOINT, 1))
                except KeyError:
                    self.rpdo = None
        # what the master configured before NMT start, read once (an SDO-server read per
        # SYNC would cost more than the rest of the SYNC answer)
        for key in _PARAMS[self.role]:
            self.params[key] = int(self.od(*key))
        self.nmt = cia.HB_OPERATIONAL

    def reset(self, communication_only: bool) -> None:
        store = self.node.data_store
        for index in list(store):
            if index < 0x2000 or not communication_only:
                del store[index]
        self.tpdo = self.rpdo = None
        self.hb_ms = int(self.od(cia.OD_HEARTBEAT_PRODUCER))  # back to the EDS default
        self.nmt = cia.HB_PRE_OPERATIONAL


class CanopenEmulator(CanEmulator):
    def __init__(
        self,
        bus: can.BusABC,
        eds: dict[str, str],
        node_ids: dict[str, int],
        plant: Plant,
        options: CanopenEmulatorOptions,
        period: float,
        u_full_scale: float = 10.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        super().__init__(bus, None, plant, options, period, False, u_full_scale, clock)  # type: ignore[arg-type]
        self.copts = options
        self.u_full_scale = u_full_scale
        self.network = _Net(bus)  # no notifier: run() feeds the library what it must see
        self.dev: dict[str, Device] = {}
        for role in ROLES:
            node = canopen.LocalNode(node_ids[role], canopen.import_od(eds[role], node_ids[role]))
            self.network.add_node(node)
            self.dev[role] = Device(role, node)
            node.add_read_callback(self._make_reader(role))
            node.add_write_callback(self._make_writer(role))
        self._sdo_ids = {cia.COB_SDO_RX + d.id: d for d in self.dev.values()}
        self.valve = self.dev["valve"]
        self.sw = cia.SW_INIT  # valve status word (RMHD)
        self.cw = 0
        self.sp = 0  # newest spool setpoint [increments], applied at SYNC
        self.cw_pending: int | None = None
        self.fault_code = 0
        self.heartbeat_period = 0.1
        self.rx_timeout = math.inf
        self._last_hb = 0.0
        self._x_last = 0.0
        self.count.update({"nmt": 0, "sdo": 0, "emcy_tx": 0, "valve_faults": 0})
        self._fault_injected = False

    # ------------------------------------------------------------------ OD callbacks
    def _make_reader(self, role: str) -> Callable[..., Any]:
        def read(index: int, subindex: int, od: Any) -> Any:
            if role in self.copts.wrong_identity and (index, subindex) == (cia.OD_IDENTITY, 2):
                return (int(od.default) + 1) & 0xFFFFFFFF
            if role == "valve" and index == cia.OD_STATUS_WORD:
                return self.sw
            if role == "position" and index == cia.OD_POSITION_VALUE:
                return self._position_raw(self._x_last)
            return None

        return read

    def _make_writer(self, role: str) -> Callable[..., None]:
        def write(index: int, subindex: int, od: Any, data: bytes) -> None:
            if role in self.copts.refuse_mapping and index in (0x1600, 0x1A00) and subindex:
                raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            if index == cia.OD_HEARTBEAT_PRODUCER:  # cached: read every heartbeat
                self.dev[role].hb_ms = int.from_bytes(data[:2], "little")
                self._update_heartbeat_period()

        return write

    # ------------------------------------------------------------------ frames
    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_extended_id:
            return
        aid = msg.arbitration_id
        v = self.valve
        if aid == cia.COB_SYNC:
            self._check_rx_timeout(now)
            self._on_sync(msg, now)
        elif v.rpdo is not None and aid == v.rpdo.cob_id and v.nmt == cia.HB_OPERATIONAL:
            self._on_setpoint(msg, now)
        elif aid == cia.COB_NMT and len(msg.data) == 2:
            self._on_nmt(msg.data[0], msg.data[1], now)
        elif aid in self._sdo_ids:
            self.count["sdo"] += 1
            self.network.notify(aid, msg.data, msg.timestamp)  # the library's SDO server

    def _on_nmt(self, cmd: int, target: int, now: float) -> None:
        self.count["nmt"] += 1
        for d in self.dev.values():
            if target not in (0, d.id):
                continue
            if cmd == cia.NMT_START:
                try:
                    d.start()
                except ValueError:
                    d.nmt = cia.HB_PRE_OPERATIONAL  # a mapping it cannot run: stays put
                if d is self.valve:
                    ms = int(d.od(0x1400, 5))  # RPDO1 event timer = deadline monitoring
                    self.rx_timeout = ms / 1000.0 if ms else math.inf
            elif cmd in (cia.NMT_STOP, cia.NMT_PRE_OPERATIONAL):
                d.nmt = cia.HB_STOPPED if cmd == cia.NMT_STOP else cia.HB_PRE_OPERATIONAL
                if d is self.valve and not cia.valve_faulted(self.sw):
                    # no PDOs any more: the spool to its fail-safe position, no deadline
                    # (what a valve does here is its 0x1029 error behaviour: vendor's)
                    self.sw, self.armed, self.cw_pending = cia.SW_DISABLED, False, None
                    self.u_applied = self.opts.failsafe_u
            elif cmd in (cia.NMT_RESET_NODE, cia.NMT_RESET_COMMUNICATION):
                d.reset(cmd == cia.NMT_RESET_COMMUNICATION)
                if d is self.valve:
                    self._valve_reset()
                self._send(can.Message(arbitration_id=cia.COB_HEARTBEAT + d.id,
                                       data=bytes([cia.HB_BOOTUP]), is_extended_id=False),
                           now - self.t_start)
        self._update_heartbeat_period()

    def _valve_reset(self) -> None:
        self.sw, self.cw, self.sp, self.cw_pending = cia.SW_INIT, 0, 0, None
        self.armed = self.failsafe = False
        self.fault_code = 0

    def _update_heartbeat_period(self) -> None:
        on = [d.hb_ms for d in self.dev.values() if d.hb_ms > 0]
        self.heartbeat_period = min(on) / 1000.0 if on else 0.1
        self.next_hb = min(self.next_hb, self.clock() + self.heartbeat_period)

    def _heartbeats(self, now: float, state: int) -> None:
        elapsed = now - self.t_start
        for d in self.dev.values():
            if state == cia.HB_BOOTUP:
                s = cia.HB_BOOTUP  # power on
            elif d.hb_ms > 0:
                s = d.nmt
            else:
                continue
            self._send(can.Message(arbitration_id=cia.COB_HEARTBEAT + d.id, data=bytes([s]),
                                   is_extended_id=False), elapsed)
        self._update_heartbeat_period()
        inj = self.copts.valve_fault_after_s
        if inj is not None and elapsed >= inj and not self._fault_injected:
            self._fault_injected = True
            self._valve_fault(cia.EMCY_DEVICE_SPECIFIC, 0x81, now)

    # ------------------------------------------------------------------ the valve
    def _on_setpoint(self, msg: can.Message, now: float) -> None:
        lay = self.valve.rpdo
        if lay is None or len(msg.data) != lay.size:
            self.count["rejected"] += 1
            return
        v = lay.codec.unpack_from(msg.data)
        self.count["setpoints"] += 1
        self.last_setpoint_t = now
        self.armed = self.rx_timeout < math.inf
        cw_i, sp_i = self.valve.rpdo_slots
        self.cw_pending = v[cw_i]
        self.sp = v[sp_i]

    def _apply_control_word(self, cw: int, now: float) -> None:
        """CiA 408 device state machine, the control word's RMHD (Moog ACV TR2-TR7,
        TR10/TR11: a fault is acknowledged by the rising edge of R)."""
        prev, self.cw = self.cw, cw
        if cia.valve_faulted(self.sw):
            if cw & cia.BIT_R and not prev & cia.BIT_R:
                self.failsafe = False
                self.fault_code = 0
                self.sw = cia.SW_DISABLED if cw & cia.BIT_D else cia.SW_INIT
                self._emcy(cia.EMCY_NO_ERROR, 0, now)
            return
        if not cw & cia.BIT_D:
            self.sw = cia.SW_INIT
        elif not cw & cia.BIT_H:
            self.sw = cia.SW_DISABLED
        elif not cw & cia.BIT_M:
            self.sw = cia.SW_HOLD
        else:
            self.sw = cia.SW_ACTIVE

    def _valve_fault(self, code: int, register: int, now: float) -> None:
        self._advance(now)
        self.sw = cia.SW_FAULT_DISABLED  # the fault reaction: hydraulic fail-safe position
        self.failsafe = True
        self.fault_code = code
        self.u_applied = self.opts.failsafe_u
        self.count["failsafe_events"] += 1
        self.count["valve_faults"] += 1
        self._emcy(code, register, now)

    def _emcy(self, code: int, register: int, now: float) -> None:
        self.count["emcy_tx"] += 1
        self._send(can.Message(arbitration_id=cia.COB_EMCY + self.valve.id,
                               data=struct.pack("<HB5x", code, register), is_extended_id=False),
                   now - self.t_start)

    def _check_rx_timeout(self, now: float) -> None:
        """RPDO deadline monitoring (0x1400:05 event timer): no setpoint in time."""
        if not self.armed or self.failsafe or cia.valve_faulted(self.sw):
            return
        if now - self.last_setpoint_t > self.rx_timeout:
            self.armed = False
            self._valve_fault(cia.EMCY_RPDO_TIMEOUT, 0x11, now)

    def _valve_input(self) -> float:
        """Spool input [V] now acting on the plant, by valve state."""
        s = self.sw & cia.STATE_MASK
        ref = cia.SPOOL_FULL_SCALE
        if s == cia.SW_ACTIVE:
            return self.sp / ref * self.u_full_scale
        if s in (cia.SW_HOLD, cia.SW_FAULT_HOLD):
            hold = self.valve.params.get((cia.OD_SPOOL_HOLD_SETPOINT, 1), 0)
            return hold / ref * self.u_full_scale
        return self.opts.failsafe_u

    # ------------------------------------------------------------------ SYNC
    def _position_raw(self, x: float) -> int:
        step_nm = self.dev["position"].params.get((cia.OD_POSITION_STEP, 1)) or 1000
        return round(x * 1e9 / step_nm)

    def _on_sync(self, msg: can.Message, now: float) -> None:
        self.count["syncs"] += 1
        self.last_sync_counter = self.count["syncs"] & 0xFF
        self._advance(now)
        m = self.meas
        self.plant.measure(m)
        elapsed = now - self.t_start
        inj = self.inject
        # plain floats: round() of a numpy scalar costs ten times more
        x = float(inj.freeze("position", m.x, elapsed))
        p1 = float(inj.freeze("p1", m.p1, elapsed)) * 1e-5  # [bar], the unit 0x6131 names
        p2 = float(inj.freeze("p2", m.p2, elapsed)) * 1e-5
        self._x_last = x
        values: dict[tuple[int, int], float | int] = {
            (cia.OD_STATUS_WORD, 0): self.sw,
            (cia.OD_SPOOL_ACTUAL, 1): round(self.u_applied / self.u_full_scale
                                            * cia.SPOOL_FULL_SCALE),
            (cia.OD_POSITION_VALUE, 0): self._position_raw(x),
            (cia.OD_AI_PV_REAL, 1): p1,
            (cia.OD_AI_PV_REAL, 2): p2,
        }
        digits = self.dev["pressure"].params
        for ch, p in ((1, p1), (2, p2)):
            scale = 10 ** digits.get((cia.OD_AI_DECIMALS, ch), 3)
            values[(cia.OD_AI_PV_INT, ch)] = round(p * scale)
        delay = inj.delay(elapsed)
        if delay:
            time.sleep(delay)
        for d in self.dev.values():
            lay = d.tpdo
            if lay is None or d.nmt != cia.HB_OPERATIONAL:
                continue
            data = lay.codec.pack(*[values.get(key, 0) for key in d.order])
            self._send(can.Message(arbitration_id=lay.cob_id, data=data, is_extended_id=False),
                       elapsed)
        # synchronous RPDO: the newest control word and setpoint act from this SYNC on
        if self.cw_pending is not None:
            self._apply_control_word(self.cw_pending, now)
            self.cw_pending = None
        self.u_applied = self._valve_input()

    def stats(self) -> dict[str, Any]:
        d = super().stats()
        d["valve_state"] = cia.valve_state(self.sw)
        d["nmt"] = {r: cia.HB_NAMES.get(dv.nmt, hex(dv.nmt)) for r, dv in self.dev.items()}
        return d
