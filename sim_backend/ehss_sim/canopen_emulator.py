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
- on SYNC (synchronous TPDOs, transmission type 1): integrate the plant up to the SYNC's
  receipt (its kernel timestamp: when a device on the wire would sample), sample,
  send each operational node's TPDO1 packed by the map the master configured, then apply
  the valve's RPDO received before it if that RPDO is synchronous (transmission type
  1..240, CiA 301 7.2.2.3); an asynchronous RPDO (254/255) is applied on receipt;
- the valve's device state machine (control word RMHD -> INIT / DISABLED / HOLD /
  ACTIVE, the setpoint effective only in ACTIVE, the hold setpoint 0x6314 in HOLD, the
  fail-safe input in DISABLED), written by RPDO or by SDO (0x6040), its fault states (RPDO
  deadline 0x1400:05 exceeded while operational: EMCY 0x8250; an injected device fault:
  EMCY 0xFF00) ending in FAULT_DISABLED or FAULT_HOLD (the personality's fault reaction,
  Moog ACV TR8/TR9), the newest error in 0x1003:01, a fault left only by the transition
  of its own state (TR10 0001 -> 1001, TR11 0011 -> 1011, TR14 0000 -> 1000: the rising
  edge of R on that state's pattern), then EMCY 0x0000;
- NMT reset communication stops the PDOs and resets 0x1000-0x1FFF but keeps the device
  state machine (Moog ACV 2.9.6); reset node restarts the application (INIT, 2.9.5);
- the existing fault injection (drop, delay, freeze, stopped heartbeats, death) plus
  ``wrong_identity``, ``refuse_mapping`` and ``valve_fault_after_s`` (or on demand:
  `device_fault_now`, the rig-emulator's SIGUSR1).

Vendor behaviours (fixed mappings, TPDOs on a timer as well as on SYNC, no RTR, other
scalings, FAULT_HOLD) come from a ``Personality`` (ehss_sim.canopen_personality).

The run loop, plant integration and frame dropping are CanEmulator's (subclassed).
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal

import can
import canopen
from canopen.sdo import SdoAbortedError
from ehss_drivers import cia
from pydantic import Field

from ehss_sim.can_emulator import CanEmulator, EmulatorOptions
from ehss_sim.canopen_personality import Personality, personality
from ehss_sim.plant import Plant

Role = Literal["valve", "position", "pressure", "pressure2"]
ROLES: tuple[Role, ...] = ("valve", "position", "pressure")
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_READ_ONLY = 0x06010002
ABORT_VALUE_RANGE = 0x06090030
ABORT_LOCAL_CONTROL = 0x08000021  # "cannot be transferred ... because of local control"
_PRESSURE_PV = (cia.OD_AI_PV_INT, cia.OD_AI_PV_INT16, cia.OD_AI_PV_REAL)
_PARAMS = {
    "valve": [(cia.OD_SPOOL_HOLD_SETPOINT, 1)],
    "position": [(cia.OD_POSITION_STEP, 1)],
    "pressure": [(cia.OD_AI_DECIMALS, 1), (cia.OD_AI_DECIMALS, 2)],
    "pressure2": [(cia.OD_AI_DECIMALS, 1)],
}


class CanopenEmulatorOptions(EmulatorOptions):
    """``[rig.options.emulator]`` for the canopen profile."""

    wrong_identity: list[Role] = Field(
        default_factory=list, description="these nodes answer 0x1018:02 with a wrong product code"
    )
    refuse_mapping: list[Role] = Field(
        default_factory=list, description="these nodes map nothing at power on and abort "
        "(0x06040041) PDO mapping writes"
    )
    valve_fault_after_s: float | None = Field(
        None, ge=0.0, description="the valve detects a device fault after this long [s]"
    )
    reboot_on_sdo: dict[str, int] = Field(
        default_factory=dict, description="role -> the node reboots (boot-up, OD back to the "
        "EDS) at this SDO request of the first bring-up (a brown-out mid-bring-up)"
    )
    personality: str = Field("reference", description="vendor behaviours, comma-separated "
                             "(ehss_sim.canopen_personality)")
    initial_valve_state: Literal["INIT", "FAULT_DISABLED", "FAULT_HOLD", "ACTIVE"] = Field(
        "INIT", description="the valve's state at power on (a valve left so by a previous "
        "master), with EMCY code 0x8250 in 0x1003:01 for the fault states"
    )
    valve_local: Literal["off", "selectable", "fixed"] = Field(
        "off", description="the valve in local mode at power on (status word bit 4, 0x604F "
        "= 1: its control word does not come from the bus): `selectable`, writing 0x604F = "
        "0 gives the bus control; `fixed`, a local switch holds it (the write aborts "
        "0x08000021)"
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

    def __init__(self, role: str, node: canopen.LocalNode, persona: Personality,
                 empty_maps: bool = False) -> None:
        self.role, self.node, self.persona = role, node, persona
        self.empty_maps = empty_maps  # refuse_mapping: nothing mapped, so it must be mapped
        self.id: int = int(node.id or 0)
        self.nmt = cia.HB_PRE_OPERATIONAL
        self.tpdo: cia.PdoLayout | None = None
        self.rpdo: cia.PdoLayout | None = None
        self.rpdo_sync = True  # the valve's RPDO1 transmission type is synchronous
        self.timer_s = 0.0  # TPDO1 event timer the device also sends on (personality)
        self.next_timer = math.inf
        self.order: list[tuple[int, int]] = []  # TPDO1 fields in packing order
        self.rpdo_slots = (0, 1)  # valve RPDO1: control word, spool setpoint
        self.params: dict[tuple[int, int], int] = {}  # parameters the SYNC path reads
        # consumer heartbeat 0x1016: sub -> (node id, time [s]) and the watched nodes'
        # newest heartbeat, from the first one after the entry was written (CiA 301 7.2.8.3.2)
        self.consumer: dict[int, tuple[int, float]] = {}
        self.watch_t: dict[int, float] = {}
        self.behaviour = 0  # 0x1029:01: 0 pre-operational, 1 no change, 2 stopped
        self.preset()
        self.hb_ms = int(self.od(cia.OD_HEARTBEAT_PRODUCER))  # 0x1017, kept by the writer

    def preset(self) -> None:
        """What this vendor's device holds where the EDS says otherwise (power on, reset)."""
        p, store = self.persona, self.node.data_store
        od: Any = self.node.object_dictionary

        def put(index: int, sub: int, value: int) -> None:
            obj = od.get(index, None)
            if obj is not None and hasattr(obj, "subindices"):
                var = obj.get(sub, None)
            else:
                var = obj if sub == 0 else None
            if var is not None:
                store.setdefault(index, {})[sub] = var.encode_raw(value)

        if self.role == "position" and p.position_step_nm:
            put(cia.OD_POSITION_STEP, 1, p.position_step_nm)
        if self.role.startswith("pressure") and p.pressure_decimals is not None:
            for ch in (1, 2):
                put(cia.OD_AI_DECIMALS, ch, p.pressure_decimals)
        if self.role in p.timer_ms:
            put(0x1800, 5, p.timer_ms[self.role])
        if self.empty_maps:
            for mapi in (0x1600, 0x1A00):
                put(mapi, 0, 0)
        if p.no_rtr:
            for com in (0x1400, 0x1800):
                if com in od:
                    cob = int(self.od(com, 1))
                    put(com, 1, cob | cia.PDO_NO_RTR)

    def od(self, index: int, sub: int = 0) -> Any:
        obj: Any = self.node.sdo[index]
        return (obj if sub == 0 and not hasattr(obj, "__getitem__") else obj[sub]).raw

    def start(self) -> None:
        """NMT operational: the PDO configuration the master wrote becomes the one used."""
        self.node.tpdo.read()  # the library reads the local object dictionary
        self.tpdo = cia.layout_of(self.node.tpdo[1]) if self.node.tpdo[1].enabled else None
        self.order = sorted(self.tpdo.fields, key=self.tpdo.fields.__getitem__) \
            if self.tpdo else []
        timer_ms = int(self.od(0x1800, 5)) if self.role in self.persona.timer_ms else 0
        self.timer_s = timer_ms / 1000.0
        self.next_timer = time.perf_counter() + self.timer_s if timer_ms else math.inf
        if self.role == "valve":
            self.node.rpdo.read()
            self.rpdo = cia.layout_of(self.node.rpdo[1]) if self.node.rpdo[1].enabled else None
            self.rpdo_sync = int(self.od(0x1400, 2)) <= cia.TRANS_SYNC_MAX
            if self.rpdo is not None:
                try:  # a map without control word and setpoint: the valve cannot run it
                    self.rpdo_slots = (self.rpdo.slot(cia.OD_CONTROL_WORD),
                                       self.rpdo.slot(cia.OD_SPOOL_SETPOINT, 1))
                except KeyError:
                    self.rpdo = None
        # what the master configured before NMT start, read once (an SDO-server read per
        # SYNC would cost more than the rest of the SYNC answer)
        self.read_params()
        self.nmt = cia.HB_OPERATIONAL

    def read_params(self) -> None:
        for key in _PARAMS[self.role]:
            if self.has(*key):
                self.params[key] = int(self.od(*key))

    def has(self, index: int, sub: int = 0) -> bool:
        od: Any = self.node.object_dictionary
        return index in od and (sub == 0 or sub in od[index])

    def reset(self, communication_only: bool) -> None:
        store = self.node.data_store
        for index in list(store):
            if index < 0x2000 or not communication_only:
                del store[index]
        self.preset()
        self.tpdo = self.rpdo = None
        self.next_timer = math.inf
        self.consumer, self.watch_t, self.behaviour = {}, {}, 0  # EDS defaults: none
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
        self.persona = personality(options.personality)
        self.u_full_scale = u_full_scale
        self.network = _Net(bus)  # no notifier: run() feeds the library what it must see
        self.dev: dict[str, Device] = {}
        for role in eds:
            node = canopen.LocalNode(node_ids[role], canopen.import_od(eds[role], node_ids[role]))
            self.network.add_node(node)
            self.dev[role] = Device(role, node, self.persona, role in options.refuse_mapping)
            node.add_read_callback(self._make_reader(role))
            node.add_write_callback(self._make_writer(role))
        self._sdo_ids = {cia.COB_SDO_RX + d.id: d for d in self.dev.values()}
        self._sdo_seen: dict[str, int] = dict.fromkeys(self.dev, 0)
        self.valve = self.dev["valve"]
        self.sw = cia.SW_INIT  # valve status word (RMHD)
        self.cw = 0
        self.sp = 0  # newest spool setpoint [increments]
        self.cw_pending: int | None = None
        self.sp_pending = 0
        self.fault_code = 0
        self.error_field: deque[int] = deque(maxlen=8)  # 0x1003, newest first
        self.heartbeat_period = 0.1
        self.rx_timeout = math.inf
        self._last_hb = 0.0
        self._x_last = 0.0
        self.count.update({"nmt": 0, "sdo": 0, "emcy_tx": 0, "valve_faults": 0,
                           "timer_tpdos": 0, "rpdo_applied_at_receipt": 0})
        self.emcy_log: list[str] = []  # every EMCY the valve sent, "0x8250@1.234"
        self.state_log: list[str] = [cia.valve_state(self.sw)]  # every state it entered
        self._fault_injected = False
        self.fault_request = 0  # an EMCY code another thread asks the valve to fault with
        self.local = options.valve_local != "off"  # 0x604F = 1: not the bus' control word
        self._watched: set[int] = set()  # heartbeat COB-IDs some device consumes
        self.heartbeat_lost: list[str] = []  # "valve@12.345 (silent 301 ms)" per event
        self._initial_state(options.initial_valve_state)

    def _initial_state(self, name: str) -> None:
        if name == "INIT":
            return
        sw = {"FAULT_DISABLED": cia.SW_FAULT_DISABLED, "FAULT_HOLD": cia.SW_FAULT_HOLD,
              "ACTIVE": cia.SW_ACTIVE}[name]
        self._set_state(sw)
        self.cw = sw & 0x07
        if cia.valve_faulted(sw):
            self.failsafe = True
            self.fault_code = cia.EMCY_RPDO_TIMEOUT
            self.error_field.appendleft(cia.EMCY_RPDO_TIMEOUT)
        else:  # left ACTIVE with a setpoint, its RPDOs stopped (no deadline)
            self.sp = cia.SPOOL_FULL_SCALE // 20
        self.u_applied = self._valve_input()

    def _set_state(self, sw: int) -> None:
        if sw != self.sw:
            self.sw = sw
            self.state_log.append(cia.valve_state(sw))
            if len(self.state_log) > 64:
                del self.state_log[1:2]

    # ------------------------------------------------------------------ OD callbacks
    def _make_reader(self, role: str) -> Callable[..., Any]:
        def read(index: int, subindex: int, od: Any) -> Any:
            if role in self.copts.wrong_identity and (index, subindex) == (cia.OD_IDENTITY, 2):
                return (int(od.default) + 1) & 0xFFFFFFFF
            if role == "valve":
                if index == cia.OD_STATUS_WORD:
                    return self.sw | (cia.SW_LOCAL if self.local else 0)
                if index == cia.OD_LOCAL:
                    return int(self.local)
                if index == cia.OD_CONTROL_WORD:
                    return self.cw
                if index == cia.OD_ERROR_FIELD:
                    return len(self.error_field) if subindex == 0 else (
                        self.error_field[subindex - 1] if subindex <= len(self.error_field)
                        else 0)
                if index == cia.OD_ERROR_REGISTER:
                    return 0x11 if cia.valve_faulted(self.sw) else 0
            if role == "position" and index in (cia.OD_POSITION_VALUE, cia.OD_POSITION_CH):
                return self._position_raw(self._x_last)
            return None

        return read

    def _make_writer(self, role: str) -> Callable[..., None]:
        p = self.persona

        def write(index: int, subindex: int, od: Any, data: bytes) -> None:
            if role in self.copts.refuse_mapping and index in (0x1600, 0x1A00) and subindex:
                raise SdoAbortedError(ABORT_NOT_MAPPABLE)
            if role in p.fixed_mapping and index in (0x1600, 0x1A00):
                raise SdoAbortedError(ABORT_READ_ONLY)  # fixed mapping (read only)
            if p.timer_fixed and role in p.timer_ms and (index, subindex) == (0x1800, 5):
                raise SdoAbortedError(ABORT_READ_ONLY)
            if p.no_rtr and index in (0x1400, 0x1800) and subindex == 1 and not (
                    int.from_bytes(data[:4], "little") & cia.PDO_NO_RTR):
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # RTR is not supported
            if role == "valve" and index == cia.OD_LOCAL:
                if self.copts.valve_local == "fixed":
                    raise SdoAbortedError(ABORT_LOCAL_CONTROL)  # a local switch holds it
                self.local = bool(int.from_bytes(data[:1], "little", signed=True))
            if index == cia.OD_CONSUMER_HEARTBEAT and subindex:
                self._consume(self.dev[role], subindex, int.from_bytes(data[:4], "little"))
            if (index, subindex) == (cia.OD_ERROR_BEHAVIOUR, 1):
                self.dev[role].behaviour = data[0]
            if index == cia.OD_HEARTBEAT_PRODUCER:  # cached: read every heartbeat
                self.dev[role].hb_ms = int.from_bytes(data[:2], "little")
                self._update_heartbeat_period()
            if role == "valve" and (index, subindex) == (0x1400, 5):  # the deadline, now
                ms = int.from_bytes(data[:2], "little")
                self.rx_timeout = ms / 1000.0 if ms else math.inf
                self.last_setpoint_t = self.clock()
            if role == "valve" and index == cia.OD_CONTROL_WORD and not self.local:
                self._advance(self.clock())  # by SDO: at once
                self._apply_control_word(int.from_bytes(data[:2], "little"), self.clock())
                self.u_applied = self._valve_input()

        return write

    # ------------------------------------------------------------------ frames
    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_extended_id:
            return
        aid = msg.arbitration_id
        v = self.valve
        if aid == cia.COB_SYNC:
            self._note_sync_lag(msg, now)
            self._check_rx_timeout(self._on_wire(msg, now))
            self._on_sync(msg, now)
        elif v.rpdo is not None and aid == v.rpdo.cob_id and v.nmt == cia.HB_OPERATIONAL:
            self._on_setpoint(msg, now)
        elif aid == cia.COB_NMT and len(msg.data) == 2:
            self._on_nmt(msg.data[0], msg.data[1], now)
        elif aid in self._watched:
            self._heartbeat_seen(aid - cia.COB_HEARTBEAT, self._on_wire(msg, now))
        elif aid in self._sdo_ids:
            self.count["sdo"] += 1
            d = self._sdo_ids[aid]
            self._sdo_seen[d.role] += 1
            if self._sdo_seen[d.role] == self.copts.reboot_on_sdo.get(d.role):
                self._reboot(d, now)  # this request is lost with the node's power
                return
            self.network.notify(aid, msg.data, msg.timestamp)  # the library's SDO server

    def _reboot(self, d: Device, now: float) -> None:
        d.reset(communication_only=False)
        self._consume(d, 0, 0)
        if d is self.valve:
            self._valve_reset()
        self._send(can.Message(arbitration_id=cia.COB_HEARTBEAT + d.id,
                               data=bytes([cia.HB_BOOTUP]), is_extended_id=False),
                   now - self.t_start)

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
                    self.armed = False  # the deadline runs from the first RPDO
            elif cmd in (cia.NMT_STOP, cia.NMT_PRE_OPERATIONAL):
                self._nmt_state(d, cia.HB_STOPPED if cmd == cia.NMT_STOP
                                else cia.HB_PRE_OPERATIONAL)
            elif cmd in (cia.NMT_RESET_NODE, cia.NMT_RESET_COMMUNICATION):
                d.reset(cmd == cia.NMT_RESET_COMMUNICATION)
                self._consume(d, 0, 0)  # 0x1016 back to the EDS default: watches nothing
                if d is self.valve:
                    self.armed, self.cw_pending = False, None
                    self.rx_timeout = math.inf
                    if cmd == cia.NMT_RESET_NODE:  # the application restarts (Moog 2.9.5)
                        self._valve_reset()
                self._send(can.Message(arbitration_id=cia.COB_HEARTBEAT + d.id,
                                       data=bytes([cia.HB_BOOTUP]), is_extended_id=False),
                           now - self.t_start)
        self._update_heartbeat_period()

    # ------------------------------------------------------------------ consumer heartbeat
    def _consume(self, d: Device, sub: int, value: int) -> None:
        node, ms = value >> 16 & 0x7F, value & 0xFFFF
        if ms and node:
            d.consumer[sub] = (node, ms / 1000.0)
        else:
            d.consumer.pop(sub, None)
        d.watch_t = {n: t for n, t in d.watch_t.items()
                     if any(n == c[0] for c in d.consumer.values())}
        self._watched = {cia.COB_HEARTBEAT + c[0] for dv in self.dev.values()
                         for c in dv.consumer.values()}

    def _heartbeat_seen(self, node: int, t: float) -> None:
        for d in self.dev.values():
            if any(node == c[0] for c in d.consumer.values()):
                d.watch_t[node] = t  # monitoring runs from the first one

    def _check_heartbeats(self, now: float) -> None:
        """A watched heartbeat silent for its consumer time: a heartbeat event (CiA 301):
        EMCY 0x8130, the error behaviour 0x1029:01, the valve's fault reaction. Watching
        resumes at the next heartbeat."""
        for d in self.dev.values():
            for node, limit in d.consumer.values():
                t = d.watch_t.get(node)
                if t is None or now - t <= limit:
                    continue
                del d.watch_t[node]
                self.heartbeat_lost.append(f"{d.role}@{now - self.t_start:.3f} (node "
                                           f"{node} silent {1e3 * (now - t):.0f} ms)")
                if d is self.valve and not cia.valve_faulted(self.sw):
                    self._valve_fault(cia.EMCY_HEARTBEAT, 0x11, now)
                elif d is not self.valve:
                    self._emcy(cia.EMCY_HEARTBEAT, 0x11, now, d)
                if d.nmt == cia.HB_OPERATIONAL and d.behaviour in (0, 2):
                    self._nmt_state(d, cia.HB_PRE_OPERATIONAL if d.behaviour == 0
                                    else cia.HB_STOPPED)

    def _nmt_state(self, d: Device, state: int) -> None:
        """Pre-operational or stopped: PDOs stop, and with them the RPDO deadline; the
        device state machine is the application's and stays as it is (CiA 301)."""
        d.nmt = state
        d.next_timer = math.inf
        if d is self.valve:
            self.armed, self.cw_pending = False, None

    def _valve_reset(self) -> None:
        self._set_state(cia.SW_INIT)
        self.cw, self.sp, self.cw_pending = 0, 0, None
        self.armed = self.failsafe = False
        self.fault_code = 0
        self.rx_timeout = math.inf
        self.u_applied = self.opts.failsafe_u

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

    def device_fault_now(self) -> None:
        """The valve detects its device fault at the next SYNC (the rig-emulator's
        SIGUSR1), as `valve_fault_after_s` does at a time fixed at start."""
        self.fault_request = cia.EMCY_DEVICE_SPECIFIC

    # ------------------------------------------------------------------ the valve
    def _on_setpoint(self, msg: can.Message, now: float) -> None:
        lay = self.valve.rpdo
        if lay is None or len(msg.data) != lay.size:
            self.count["rejected"] += 1
            return
        v = lay.codec.unpack_from(msg.data)
        self.count["setpoints"] += 1
        self.last_setpoint_t = self._on_wire(msg, now)  # the deadline counts on the wire
        self.armed = self.rx_timeout < math.inf
        cw_i, sp_i = self.valve.rpdo_slots
        if self.valve.rpdo_sync:
            self.cw_pending, self.sp_pending = v[cw_i], v[sp_i]
            return
        self.count["rpdo_applied_at_receipt"] += 1  # asynchronous RPDO (254/255)
        self._advance(now)
        self.sp = v[sp_i]
        if not self.local:
            self._apply_control_word(v[cw_i], now)
        self.u_applied = self._valve_input()

    def _apply_control_word(self, cw: int, now: float) -> None:
        """CiA 408 device state machine, the control word's RMHD (Moog ACV TR2-TR7; a fault
        state is left only by its own transition, TR10/TR11/TR14: the rising edge of R
        on that state's MHD pattern; in FAULT_HOLD, H cleared goes to FAULT_DISABLED)."""
        prev, self.cw = self.cw, cw
        s = self.sw & cia.STATE_MASK
        if cia.valve_faulted(s):
            mhd = s & (cia.BIT_D | cia.BIT_H | cia.BIT_M)
            edge = cw & cia.BIT_R and not prev & cia.BIT_R
            if edge and cw & 0x07 == mhd & 0x07:
                self.failsafe = False
                self.fault_code = 0
                self._set_state(mhd | cia.BIT_R)  # FAULT_x -> x
                self._emcy(cia.EMCY_NO_ERROR, 0, now)
            elif s == cia.SW_FAULT_HOLD and not cw & cia.BIT_H:
                self._set_state(cia.SW_FAULT_DISABLED)  # TR15
            return
        if not cw & cia.BIT_D:
            self._set_state(cia.SW_INIT)
        elif not cw & cia.BIT_H:
            self._set_state(cia.SW_DISABLED)
        elif not cw & cia.BIT_M:
            self._set_state(cia.SW_HOLD)
        else:
            self._set_state(cia.SW_ACTIVE)

    def _valve_fault(self, code: int, register: int, now: float) -> None:
        """TR8 -> FAULT_REACTION -> the personality's fault state (from DISABLED or INIT
        always FAULT_DISABLED / FAULT_INIT, Moog ACV TR8)."""
        self._advance(now)
        s = self.sw & cia.STATE_MASK
        if s in (cia.SW_HOLD, cia.SW_ACTIVE) and self.persona.fault_state == "hold":
            self._set_state(cia.SW_FAULT_HOLD)
        elif s == cia.SW_INIT:
            self._set_state(0)  # FAULT_INIT
        else:
            self._set_state(cia.SW_FAULT_DISABLED)
        self.failsafe = True
        self.fault_code = code
        self.error_field.appendleft(code)
        self.u_applied = self._valve_input()
        self.count["failsafe_events"] += 1
        self.count["valve_faults"] += 1
        self._emcy(code, register, now)

    def _emcy(self, code: int, register: int, now: float, d: Device | None = None) -> None:
        d = d or self.valve
        self.count["emcy_tx"] += 1
        if d is self.valve:
            self.emcy_log.append(f"0x{code:04X}@{now - self.t_start:.3f}")
        self._send(can.Message(arbitration_id=cia.COB_EMCY + d.id,
                               data=struct.pack("<HB5x", code, register), is_extended_id=False),
                   now - self.t_start)

    def _check_rx_timeout(self, now: float) -> None:
        """RPDO deadline monitoring (0x1400:05 event timer), while operational; the run
        loop calls it on every SYNC and when idle, so the TPDO timers run here too."""
        if self.persona.timer_ms:
            self._timer_tpdos(now)
        if self._watched:
            self._check_heartbeats(now)
        if (not self.armed or self.failsafe or cia.valve_faulted(self.sw)
                or self.valve.nmt != cia.HB_OPERATIONAL):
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

    def _values(self, now: float) -> dict[Any, float | int]:
        """Every mappable process value of the three devices, sampled now."""
        m = self.meas
        self.plant.measure(m)
        elapsed = now - self.t_start
        inj = self.inject
        # plain floats: round() of a numpy scalar costs ten times more
        x = float(inj.freeze("position", m.x, elapsed))
        p1 = float(inj.freeze("p1", m.p1, elapsed)) * 1e-5  # [bar], the unit 0x6131 names
        p2 = float(inj.freeze("p2", m.p2, elapsed)) * 1e-5
        self._x_last = x
        raw_x = self._position_raw(x)
        values: dict[Any, float | int] = {  # (index, sub) or (index, sub, role)
            (cia.OD_STATUS_WORD, 0): self.sw | (cia.SW_LOCAL if self.local else 0),
            (cia.OD_SPOOL_ACTUAL, 1): round(self.u_applied / self.u_full_scale
                                            * cia.SPOOL_FULL_SCALE),
            (cia.OD_POSITION_VALUE, 0): raw_x,
            (cia.OD_POSITION_CH, 1): raw_x,
            (cia.OD_AI_PV_REAL, 1): p1,
            (cia.OD_AI_PV_REAL, 2): p2,
        }
        for role, chans in (("pressure", ((1, p1), (2, p2))), ("pressure2", ((1, p2),))):
            d = self.dev.get(role)
            if d is None:
                continue
            for ch, p in chans:
                scale = 10 ** d.params.get((cia.OD_AI_DECIMALS, ch), 3)
                values[(cia.OD_AI_PV_INT, ch, role)] = round(p * scale)
                values[(cia.OD_AI_PV_INT16, ch, role)] = max(-32768, min(32767, round(p * scale)))
                values[(cia.OD_AI_PV_REAL, ch, role)] = p
        return values

    def _pack(self, d: Device, values: dict[Any, float | int]) -> bytes:
        assert d.tpdo is not None
        return d.tpdo.codec.pack(*[values.get((*key, d.role), values.get(key, 0))
                                   for key in d.order])

    def _on_sync(self, msg: can.Message, now: float) -> None:
        if self.fault_request:  # taken at a SYNC, on the emulator's own thread
            code, self.fault_request = self.fault_request, 0
            self._valve_fault(code, 0x81, now)
        self.count["syncs"] += 1
        self.last_sync_counter = self.count["syncs"] & 0xFF
        # a device samples when the SYNC is on the wire, not when a process gets round to it
        t_sample = max(self.t_plant, self._on_wire(msg, now))
        self._advance(t_sample)
        values = self._values(t_sample)
        elapsed = now - self.t_start
        delay = self.inject.delay(elapsed)
        if delay:
            time.sleep(delay)
        for d in self.dev.values():
            lay = d.tpdo
            if lay is None or d.nmt != cia.HB_OPERATIONAL:
                continue
            self._send(can.Message(arbitration_id=lay.cob_id, data=self._pack(d, values),
                                   is_extended_id=False), elapsed)
        # synchronous RPDO: the control word and setpoint received before this SYNC act
        # from it on (CiA 301: "actuated at the next SYNC")
        if self.cw_pending is not None:
            self.sp = self.sp_pending
            if not self.local:  # in local mode the control word is not the bus'
                self._apply_control_word(self.cw_pending, now)
            self.cw_pending = None
        self.u_applied = self._valve_input()

    def _timer_tpdos(self, now: float) -> None:
        """A device that sends its TPDO on its event timer as well as on SYNC."""
        for d in self.dev.values():
            if now < d.next_timer or d.tpdo is None or d.nmt != cia.HB_OPERATIONAL:
                continue
            d.next_timer = now + d.timer_s
            self._advance(now)
            self.count["timer_tpdos"] += 1
            self._send(can.Message(arbitration_id=d.tpdo.cob_id,
                                   data=self._pack(d, self._values(now)),
                                   is_extended_id=False), now - self.t_start)

    def stats(self) -> dict[str, Any]:
        d = super().stats()
        d["valve_state"] = cia.valve_state(self.sw)
        d["nmt"] = {r: cia.HB_NAMES.get(dv.nmt, hex(dv.nmt)) for r, dv in self.dev.items()}
        d["personality"] = list(self.persona.names)
        d["emcy_log"] = self.emcy_log[-32:]
        d["state_log"] = self.state_log
        d["rpdo_sync"] = self.valve.rpdo_sync
        d["heartbeat_lost"] = self.heartbeat_lost[-32:]
        d["local"] = self.local
        return d
