"""Bring-up of the CANopen axis by the ``canopen`` library, the controller as NMT master,
from whatever state a previous master, a crash or a power cycle left the devices in:

1. every node's EDS/DCF is read (``canopen.import_od``) and the node added to a
   ``canopen.Network`` on our bus (ehss_drivers.canopen_sdo.Session);
2. NMT reset communication, wait for each node's boot-up. A valve keeps its device state
   machine across it (Moog ACV 2.9.6): whatever state it is in is handled in 3;
3. per node by SDO: device type 0x1000 (profile 408/406/404), identity 0x1018 field by
   field (what the config or the EDS fixes), the device name 0x1008 (a segmented
   transfer), heartbeat producer time 0x1017; the valve's state 0x6041 first of all:
   HOLD or ACTIVE are taken down to DISABLED by SDO (0x6040), local mode 0x604F is left,
   a fault state is reported with its newest error (0x1003:01) and cleared by its own
   reset transition only where ``start_fault_clear`` allows; then device mode 0x6042,
   control mode 0x6043 (written and read back), hold setpoint 0x6314, scaling 0x6311;
4. each PDO's mapping and communication parameters are read first (the library's
   ``PdoMap.read``): a PDO that already carries what is needed is kept as it is (a
   fixed-mapping device works), else PDO1 is re-mapped by the CiA 301 procedure (COB-ID
   invalid, count 0, entries, count, COB-ID valid; bit 30 as the device holds it);
   transmission type 1 (every SYNC) for TPDOs, event timers written 0 or, where the
   device refuses, accepted (the cyclic path then takes the SYNC answer among the timer
   frames); the maps the devices hold become the precompiled struct layouts of the
   1 kHz path;
5. scaling: position step 0x6005:01, pressure decimals 0x6132:n and unit 0x6131:n;
6. a node whose boot-up comes during all this (it rebooted mid-bring-up) is configured
   again from 3, at most twice, and the bring-up says so;
7. NMT start; the library's bus reader ends (joined) and the bus is handed to the
   cyclic path.

Every failure is one ``RigError`` naming the node, the object and the SDO abort code (by
name). No control word but DISABLED has been sent by then: the valve stays DISABLED.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from ehss_drivers import cia
from ehss_drivers.canopen_options import CanopenRigOptions
from ehss_drivers.canopen_sdo import ABORT_VALUE_RANGE, SdoNode, Session, abort_text
from ehss_rt.rig import RigError

PROFILE = {"valve": cia.PROFILE_VALVE, "position": cia.PROFILE_POSITION,
           "pressure": cia.PROFILE_PRESSURE, "pressure2": cia.PROFILE_PRESSURE}
Entry = tuple[int, int, int]  # (index, subindex, bits)
_RECONFIGURE = 2  # a node that reboots mid-bring-up is configured again this often


@dataclass
class Axis:
    """What the cyclic path needs, all read from the devices at bring-up."""

    node_ids: dict[str, int]
    rpdo: cia.PdoLayout  # valve: control word + spool setpoint
    tpdo: dict[str, cia.PdoLayout]  # valve: status + spool actual; position; pressure(s)
    rpdo_sync: bool = True  # the valve applies the RPDO at the next SYNC (else on receipt)
    spool_reference: int = cia.SPOOL_FULL_SCALE  # 0x6311:01, increments that are 100 %
    position_key: tuple[int, int] = (cia.OD_POSITION_VALUE, 0)
    position_step_m: float = 1e-6
    pressure_keys: tuple[tuple[str, tuple[int, int]], ...] = (
        ("pressure", (cia.OD_AI_PV_INT, 1)), ("pressure", (cia.OD_AI_PV_INT, 2)))
    pressure_scale: tuple[float, float] = (1e5, 1e5)  # [Pa] per raw count, p1 and p2
    identity: dict[str, dict[str, int]] = field(default_factory=dict)
    device_names: dict[str, str] = field(default_factory=dict)
    timer_roles: frozenset[str] = frozenset()  # TPDOs sent on a timer as well as on SYNC
    watch: dict[str, int] = field(default_factory=dict)  # role -> 0x1016 sub watching us
    ods: dict[str, canopen.ObjectDictionary] = field(default_factory=dict)  # for the stop
    found: list[str] = field(default_factory=list)  # what bring-up found and did about it
    valve_fault: str = ""  # a fault found at start and not cleared (option), else ""


def _pressure_choices(opts: CanopenRigOptions, n: SdoNode, channels: tuple[int, ...]
                      ) -> list[list[Entry]]:
    kinds = [opts.pressure_objects] if opts.pressure_objects else ["integer", "integer16",
                                                                     "real"]
    out = []
    for kind in kinds:
        index, bits = cia.PRESSURE_OBJECTS[kind]
        if opts.pressure_objects or all(n.has(index, ch) for ch in channels):
            out.append([(index, ch, bits) for ch in channels])
    return out


def _position_choices(opts: CanopenRigOptions, n: SdoNode) -> list[list[Entry]]:
    keys = {"0x6004": (cia.OD_POSITION_VALUE, 0), "0x6020": (cia.OD_POSITION_CH, 1)}
    names = [opts.position_object] if opts.position_object else ["0x6004", "0x6020"]
    return [[(*keys[k], 32)] for k in names
            if opts.position_object or n.has(*keys[k])]


class _Config:
    """The configuration of one node; `run` is repeated for a node that reboots."""

    def __init__(self, n: SdoNode, opts: CanopenRigOptions, found: list[str]) -> None:
        self.n, self.opts, self.found = n, opts, found
        self.timer = False
        self.valve_fault = ""

    # ------------------------------------------------------------------ identity
    def check_profile(self) -> None:
        n, want = self.n, PROFILE[self.n.role]
        got = int(n.read(cia.OD_DEVICE_TYPE, 0, "device type"))
        if got & 0xFFFF != want:
            raise RigError("wrong_identity", f"{n.where()}: device type 0x1000 = "
                           f"0x{got:08X}, profile {got & 0xFFFF}, expected CiA {want}; "
                           "valve left disabled")

    def expected_identity(self) -> dict[str, tuple[int, int]]:
        """name -> (value, mask) to compare: the config's values exactly; else what the
        EDS fixes: its 0x1018 defaults or [DeviceInfo] vendor and product; of an EDS
        revision only the major number (high 16 bits, CiA 306: the minor one changes
        with compatible firmware); the serial only from the config."""
        n = self.n
        cfg = self.opts.nodes.of(n.role).identity.model_dump()
        od: Any = n.node.object_dictionary
        info = od.device_information
        eds = {"vendor_id": info.vendor_number, "product_code": info.product_number,
               "revision": info.revision_number}
        out: dict[str, tuple[int, int]] = {}
        for sub, name in enumerate(("vendor_id", "product_code", "revision", "serial"), 1):
            if cfg.get(name) is not None:
                out[name] = (int(cfg[name]), 0xFFFFFFFF)
                continue
            default = od[cia.OD_IDENTITY][sub].default if n.has(cia.OD_IDENTITY, sub) \
                else None
            value = eds.get(name) if default in (None, 0) else default
            if name != "serial" and value:
                out[name] = (int(value), 0xFFFF0000 if name == "revision" else 0xFFFFFFFF)
        return out

    def check_identity(self) -> dict[str, int]:
        n = self.n
        names = ("vendor_id", "product_code", "revision", "serial")
        seen = {name: int(n.read(cia.OD_IDENTITY, sub, f"identity {name}"))
                for sub, name in enumerate(names, 1)}
        bad = [f"{name} = 0x{seen[name]:08X}, expected 0x{want:08X}"
               + (" (major revision)" if mask != 0xFFFFFFFF else "")
               for name, (want, mask) in self.expected_identity().items()
               if seen[name] & mask != want & mask]
        if bad:
            raise RigError("wrong_identity", f"{n.where()}: identity 0x1018 "
                           f"{'; '.join(bad)} (config or EDS); not the configured device, "
                           "valve left disabled")
        return seen

    def device_name(self) -> str:
        if not self.n.has(cia.OD_DEVICE_NAME):
            return ""
        return str(self.n.read(cia.OD_DEVICE_NAME, 0, "device name")).strip("\x00 ")

    # ------------------------------------------------------------------ our heartbeat
    def watch_master(self) -> int:
        """Consumer heartbeat 0x1016 on our node id and error behaviour 0x1029:01, written
        and read back: a device that stops hearing this master (a crash of the service)
        reacts by itself within consumer_heartbeat_ms, whatever its RPDO deadline.
        Returns the 0x1016 sub-index used (0: not watched)."""
        n, opts = self.n, self.opts
        ms, me = opts.consumer_heartbeat_ms, opts.nodes.controller
        if not ms:
            return 0
        if not n.has(cia.OD_CONSUMER_HEARTBEAT, 1):
            if n.role in opts.consumer_heartbeat_required:
                raise RigError("heartbeat_consumer", f"{n.where()}: no consumer heartbeat "
                               "0x1016 in its EDS (consumer_heartbeat_required); valve "
                               "left disabled")
            self.found.append(f"{n.where()}: no consumer heartbeat 0x1016: does not watch "
                              "this master (its RPDO deadline or nothing covers a crash)")
            return 0
        # the entry already watching our node id, else sub 1 (two entries for one node
        # abort 0x06040043)
        od: Any = n.node.object_dictionary[cia.OD_CONSUMER_HEARTBEAT]
        subs = sorted(k for k in od.subindices if k)
        sub = 1
        for k in subs:
            if (int(n.read(cia.OD_CONSUMER_HEARTBEAT, k, f"consumer heartbeat {k}")) >> 16
                    & 0x7F) == me:
                sub = k
                break
        value = me << 16 | ms
        what = f"consumer heartbeat {sub} (node {me}, {ms} ms)"
        n.write(cia.OD_CONSUMER_HEARTBEAT, sub, value, what)
        got = int(n.read(cia.OD_CONSUMER_HEARTBEAT, sub, what))
        if got & 0x7FFFFF != value:
            raise RigError("heartbeat_consumer", f"{n.where()}: 0x1016:{sub:02X} reads "
                           f"0x{got:08X} after writing 0x{value:08X} ({what}); valve left "
                           "disabled")
        behaviour = cia.ERROR_BEHAVIOUR[opts.error_behaviour]
        if n.has(cia.OD_ERROR_BEHAVIOUR, 1):
            what = f"error behaviour, communication ({opts.error_behaviour})"
            n.write(cia.OD_ERROR_BEHAVIOUR, 1, behaviour, what)
            got = int(n.read(cia.OD_ERROR_BEHAVIOUR, 1, what))
            if got != behaviour:
                raise RigError("heartbeat_consumer", f"{n.where()}: 0x1029:01 reads {got} "
                               f"after writing {behaviour} ({what}); valve left disabled")
            how: str = opts.error_behaviour
        else:
            how = "its own error behaviour (no 0x1029)"
        self.found.append(f"{n.where()}: watches this master's heartbeat ({ms} ms, "
                          f"0x1016:{sub:02X}), then {how}")
        return sub

    # ------------------------------------------------------------------ the valve
    def valve_state(self) -> None:
        """Whatever state the valve is in, to DISABLED or INIT (or a fault left as it is
        where the option does not allow clearing it), by SDO: nothing moves the spool."""
        n = self.n
        sw = int(n.read(cia.OD_STATUS_WORD, 0, "status word"))
        why = "0x604F not writable"
        if sw & cia.SW_LOCAL and n.writable(cia.OD_LOCAL):
            try:
                n.write(cia.OD_LOCAL, 0, 0, "local mode off (control word from the bus)")
                self.found.append(f"{n.where()}: was in local mode (0x604F): set to bus")
            except RigError as exc:  # a local switch on the device holds it (0x08000021)
                if getattr(exc, "abort_code", None) is None:
                    raise
                why = f"writing 0x604F = 0 refused: {abort_text(exc.abort_code)}"  # type: ignore[attr-defined]
            sw = int(n.read(cia.OD_STATUS_WORD, 0, "status word"))
        if sw & cia.SW_LOCAL:
            raise RigError("valve_local", f"{n.where()}: valve in local mode (status word "
                           f"0x{sw:04X} bit 4, {why}): the bus has no control; switch the "
                           "valve to remote (bus) control and start again; valve left as "
                           "it is")
        state = cia.valve_state(sw)
        if sw & cia.STATE_MASK in (cia.SW_HOLD, cia.SW_ACTIVE):
            self._to_disabled(f"found in {state}")
        elif cia.valve_faulted(sw):
            self._fault_found(sw)

    def _to_disabled(self, why: str, first: tuple[int, ...] = ()) -> int:
        n = self.n
        for cw in (*first, cia.CW_DISABLED):
            n.write(cia.OD_CONTROL_WORD, 0, cw, f"control word 0x{cw:02X} ({why})")
        deadline = time.monotonic() + self.opts.dsm_timeout_s
        while True:
            sw = int(n.read(cia.OD_STATUS_WORD, 0, "status word"))
            if sw & cia.STATE_MASK == cia.SW_DISABLED or time.monotonic() > deadline:
                break
        self.found.append(f"{n.where()}: {why}: now {cia.valve_state(sw)} "
                          f"(control word by SDO)")
        return sw

    def _fault_found(self, sw: int) -> None:
        n, mode = self.n, self.opts.start_fault_clear
        code = -1
        if n.has(cia.OD_ERROR_FIELD, 1):
            try:
                code = int(n.read(cia.OD_ERROR_FIELD, 1, "newest error")) & 0xFFFF
            except RigError:
                code = -1  # an empty error history aborts (0x08000024) on some devices
        what = (f"found in {cia.valve_state(sw)} (status word 0x{sw:04X}), newest error "
                f"{cia.emcy_text(code) if code >= 0 else 'unknown (no 0x1003:01)'}")
        allowed = mode == "any" or (mode == "communication" and code >= 0
                                    and cia.communication_error(code))
        if not allowed:
            self.valve_fault = f"valve {what}: not cleared (start_fault_clear = {mode})"
            self.found.append(f"{n.where()}: {self.valve_fault}")
            return
        sw = self._to_disabled(f"{what}, cleared (start_fault_clear = {mode})",
                               cia.reset_pattern(sw))
        if cia.valve_faulted(sw):
            self.valve_fault = f"valve {what}: the reset did not clear it"

    def valve_params(self, axis: dict[str, Any]) -> None:
        n, opts = self.n, self.opts
        n.write(cia.OD_DEVICE_MODE, 0, cia.DEVICE_MODE_BUS, "device mode = setpoint via bus")
        if n.has(cia.OD_CONTROL_MODE):
            if n.writable(cia.OD_CONTROL_MODE):
                n.write(cia.OD_CONTROL_MODE, 0, opts.control_mode, "control mode")
            got = int(n.read(cia.OD_CONTROL_MODE, 0, "control mode"))
            if got != opts.control_mode:
                raise RigError("valve_mode", f"{n.where()}: control mode 0x6043 = {got}, "
                               f"configured {opts.control_mode} (2 = spool position closed "
                               "loop): the valve would take the setpoint 0x6300 otherwise; "
                               "valve left disabled")
        ref = cia.SPOOL_FULL_SCALE
        if n.has(cia.OD_SPOOL_REFERENCE, 1):
            ref = int(n.read(cia.OD_SPOOL_REFERENCE, 1, "spool reference value (100 %)"))
        if n.has(cia.OD_SPOOL_HOLD_SETPOINT, 1):
            n.write(cia.OD_SPOOL_HOLD_SETPOINT, 1, round(opts.hold_setpoint_pct / 100 * ref),
                    "spool hold setpoint")
        axis["spool_reference"] = ref

    # ------------------------------------------------------------------ PDOs
    def _pdos(self, kind: str) -> list[Any]:
        com0 = 0x1400 if kind == "rpdo" else 0x1800
        maps = self.n.node.rpdo if kind == "rpdo" else self.n.node.tpdo
        return [maps[i] for i in range(1, 5) if self.n.has(com0 + i - 1, 1)]

    def pdo(self, kind: str, choices: list[list[Entry]], trans: int,
            timer_ms: int | None) -> cia.PdoLayout:
        """Keep the PDO that already carries one of `choices`, else re-map PDO1 to the
        first; then its transmission type and event timer; the map it holds is read."""
        n = self.n
        pdos = self._pdos(kind)
        if not pdos or not choices:
            raise RigError("mapping_refused", f"{n.where()}: its EDS has no {kind.upper()} "
                           "or none of the objects this axis needs; valve left disabled")
        chosen, entries = None, choices[0]
        for pdo in pdos:
            self._read_pdo(pdo, kind)
            mapped = {(v.index, v.subindex) for v in pdo.map}
            for want in choices:
                if {(i, s) for i, s, _ in want} <= mapped:
                    chosen, entries = pdo, want
                    break
            if chosen is not None:
                break
        if chosen is None:
            chosen = pdos[0]
            self._remap(chosen, kind, entries, pdos)
        self._comm(chosen, kind, trans, timer_ms)
        self._read_pdo(chosen, kind)
        try:
            return cia.layout_of(chosen)
        except ValueError as exc:
            raise RigError("mapping_refused", f"{n.where()}: {self._name(chosen, kind)}: "
                           f"{exc}") from None

    @staticmethod
    def _name(pdo: Any, kind: str) -> str:
        base = 0x1600 if kind == "rpdo" else 0x1A00
        return f"{kind.upper()}{pdo.map_array.od.index - base + 1}"

    def _read_pdo(self, pdo: Any, kind: str) -> None:
        try:
            pdo.read()  # the library reads COB-ID, type and map by SDO
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise self.n.fail(exc, "reading", pdo.map_array.od.index, 0,
                              f"{self._name(pdo, kind)} mapping") from None

    def _cob_write(self, com: int, cob: int, what: str) -> None:
        """A COB-ID with bit 30 as the device holds it; a device that refuses bit 30
        clear (RTR not supported, abort 0x06090030) gets it set."""
        try:
            self.n.write(com, 1, cob, what)
        except RigError as exc:
            if getattr(exc, "abort_code", None) != ABORT_VALUE_RANGE or cob & cia.PDO_NO_RTR:
                raise
            self.n.write(com, 1, cob | cia.PDO_NO_RTR, f"{what} (no RTR)")

    def _remap(self, pdo: Any, kind: str, entries: list[Entry], pdos: list[Any]) -> None:
        n = self.n
        name = self._name(pdo, kind)
        com, mapi = pdo.com_record.od.index, pdo.map_array.od.index
        raw = int(n.read(com, 1, f"{name} COB-ID"))
        cob = raw & ~cia.PDO_COB_INVALID
        try:
            self._cob_write(com, cob | cia.PDO_COB_INVALID, f"{name} COB-ID, disable")
            n.write(mapi, 0, 0, f"{name} mapping count")
            for i, (index, sub, bits) in enumerate(entries, 1):
                n.write(mapi, i, cia.map_entry(index, sub, bits),
                        f"{name} mapping {i}: 0x{index:04X}:{sub:02X}")
            n.write(mapi, 0, len(entries), f"{name} mapping count")
        except RigError as exc:
            code = getattr(exc, "abort_code", None)
            if code == 0x06010002:  # read only: a fixed mapping that lacks the object
                held = {self._name(p, kind): [f"0x{v.index:04X}:{v.subindex:02X}"
                                              for v in p.map] for p in pdos}
                raise RigError("mapping_refused", f"{n.where()}: fixed PDO mapping (SDO "
                               f"abort {abort_text(code)} writing {mapi:04X}h); its PDOs "
                               f"carry {held}, this axis needs "
                               f"{[f'0x{i:04X}:{s:02X}' for i, s, _ in entries]}; set "
                               "pressure_objects / position_object to what it maps; valve "
                               "left disabled") from None
            raise
        self._cob_write(com, cob, f"{name} COB-ID, enable")
        self.found.append(f"{n.where()}: {name} re-mapped to "
                          f"{[f'0x{i:04X}:{s:02X}' for i, s, _ in entries]}")

    def _comm(self, pdo: Any, kind: str, trans: int, timer_ms: int | None) -> None:
        n = self.n
        name = self._name(pdo, kind)
        com = pdo.com_record.od.index
        raw = int(n.read(com, 1, f"{name} COB-ID"))
        got_trans = int(n.read(com, 2, f"{name} transmission type"))
        if got_trans != trans:
            if not raw & cia.PDO_COB_INVALID:
                self._cob_write(com, raw | cia.PDO_COB_INVALID, f"{name} COB-ID, disable")
            n.write(com, 2, trans, f"{name} transmission type")
            raw |= cia.PDO_COB_INVALID
        if n.has(com, 5):
            if kind == "rpdo" and timer_ms is not None:
                n.write(com, 5, timer_ms, f"{name} event timer (RPDO deadline)")
            elif kind == "tpdo" and int(n.read(com, 5, f"{name} event timer")):
                try:
                    n.write(com, 5, 0, f"{name} event timer off")
                except RigError as exc:
                    if getattr(exc, "abort_code", None) is None:
                        raise
                    ms = int(n.read(com, 5, f"{name} event timer"))
                    self.timer = True  # the cyclic path takes the SYNC answer among them
                    self.found.append(f"{n.where()}: {name} also sent every {ms} ms on "
                                      f"its event timer (writing 0 refused: "
                                      f"{abort_text(exc.abort_code)}): accepted")  # type: ignore[attr-defined]
        if raw & cia.PDO_COB_INVALID:
            self._cob_write(com, raw & ~cia.PDO_COB_INVALID, f"{name} COB-ID, enable")

    def pressure_scale(self, channels: tuple[int, ...], index: int) -> list[float]:
        n, opts = self.n, self.opts
        out = []
        for ch in channels:
            unit = opts.pressure_unit_pa
            if unit is None:
                unit = 1e5  # bar, when the device has no unit object
                if n.has(cia.OD_AI_UNIT, ch):
                    code = int(n.read(cia.OD_AI_UNIT, ch, f"physical unit PV {ch}"))
                    unit = cia.unit_pa(code)
                    if unit is None:
                        raise RigError("bad_unit", f"{n.where()}: 0x6131:{ch:02X} = "
                                       f"0x{code:08X} is not a pressure unit (CiA 303-2: "
                                       "bar 0x4E, Pa 0x22); set pressure_unit_pa")
            if index != cia.OD_AI_PV_REAL:
                digits = int(n.read(cia.OD_AI_DECIMALS, ch, f"decimal digits PV {ch}"))
                unit *= 10.0 ** -digits
            out.append(unit)
        return out


def bring_up(bus: can.BusABC, opts: CanopenRigOptions) -> Axis:
    """Configure the devices and start them; the library is done when this returns."""
    with Session(bus) as s:
        roles = opts.nodes.roles()
        for role in roles:
            dev = opts.nodes.of(role)
            path = dev.eds_path(role)
            try:
                od = canopen.import_od(path, dev.node_id)
            except Exception as exc:  # the parser raises many types for a bad file
                raise RigError("bad_eds", f"{role} node {dev.node_id}: cannot read EDS/DCF "
                               f"{path}: {type(exc).__name__}: {exc}") from None
            s.add(role, dev.node_id, od, opts.sdo_timeout_s)
        _reset_and_wait(s, opts.bootup_timeout_s)
        axis = _configure_all(s, opts)
        _start(s, opts.bootup_timeout_s if opts.heartbeat_producer_ms else 0.0)
        return axis


def _reset_and_wait(s: Session, timeout: float) -> None:
    before = {role: n.bootups for role, n in s.nodes.items()}
    for role in s.nodes:
        s.nmt(role, cia.NMT_RESET_COMMUNICATION)
    deadline = time.monotonic() + timeout
    for role, n in s.nodes.items():
        while n.bootups == before[role]:
            if time.monotonic() > deadline:
                raise RigError("node_missing", f"{n.where()}: no boot-up within {timeout} s "
                               "after NMT reset communication (node missing, wrong node id "
                               "or bit rate)")
            time.sleep(0.005)


def _start(s: Session, timeout: float) -> None:
    """NMT start, then (`timeout` > 0: heartbeats on) until each node's heartbeat says
    operational: one sent before the node took the command still says pre-operational,
    and the cyclic path would take it for a node that left operational."""
    for n in s.nodes.values():
        n.hb_state = None
    for role in s.nodes:
        s.nmt(role, cia.NMT_START)
    deadline = time.monotonic() + timeout
    for n in s.nodes.values():
        while timeout and n.hb_state != cia.HB_OPERATIONAL:
            if time.monotonic() > deadline:
                raise RigError("nmt_start", f"{n.where()}: no operational heartbeat within "
                               f"{timeout} s after NMT start")
            time.sleep(0.005)


def _configure_all(s: Session, opts: CanopenRigOptions) -> Axis:
    found: list[str] = []
    result: dict[str, Any] = {"tpdo": {}, "identity": {}, "device_names": {}, "timer": set()}
    for n in s.nodes.values():
        _configure_node(n, opts, found, result)
    # a node that rebooted after its own configuration, while another was configured
    for _ in range(_RECONFIGURE):
        again = [n for role, n in s.nodes.items() if n.bootups != result["bootups"][role]]
        if not again:
            break
        for n in again:
            found.append(f"{n.where()}: rebooted (boot-up) during bring-up: configured again")
            _configure_node(n, opts, found, result)
    p_keys = result["pressure_keys"]
    return Axis(
        node_ids={role: int(n.node.id or 0) for role, n in s.nodes.items()},
        rpdo=result["rpdo"], tpdo=result["tpdo"], rpdo_sync=opts.rpdo_transmission == "sync",
        spool_reference=result["spool_reference"], position_key=result["position_key"],
        position_step_m=result["position_step_m"], pressure_keys=tuple(p_keys),
        pressure_scale=tuple(result["pressure_scale"]),
        identity=result["identity"], device_names=result["device_names"],
        timer_roles=frozenset(result["timer"]), found=found,
        watch={role: sub for role, sub in result["watch"].items() if sub},
        ods={role: n.node.object_dictionary for role, n in s.nodes.items()},
        valve_fault=result.get("valve_fault", ""),
    )


def _configure_node(n: SdoNode, opts: CanopenRigOptions, found: list[str],
                    result: dict[str, Any]) -> None:
    """One node from scratch; a reboot during it (boot-up seen, or its SDO lost with its
    power) starts it again, at most _RECONFIGURE times."""
    result.setdefault("bootups", {})
    for attempt in range(_RECONFIGURE + 1):
        seen = n.bootups
        try:
            _configure_one(n, opts, found, result)
        except RigError:
            if n.bootups == seen or attempt == _RECONFIGURE:
                raise
            found.append(f"{n.where()}: rebooted (boot-up) during bring-up: configured again")
            continue
        if n.bootups == seen:
            result["bootups"][n.role] = seen
            return
        found.append(f"{n.where()}: rebooted (boot-up) during bring-up: configured again")
    raise RigError("bringup", f"{n.where()}: rebooted {n.bootups} times during bring-up; "
                   "valve left disabled")


def _configure_one(n: SdoNode, opts: CanopenRigOptions, found: list[str],
                   result: dict[str, Any]) -> None:
    c = _Config(n, opts, found)
    role = n.role
    if role == "valve":
        c.valve_state()  # first: a valve left ACTIVE is taken down before anything else
        result["valve_fault"] = c.valve_fault
    c.check_profile()
    result["identity"][role] = c.check_identity()
    name = c.device_name()
    if name:
        result["device_names"][role] = name
    n.write(cia.OD_HEARTBEAT_PRODUCER, 0, opts.heartbeat_producer_ms, "producer heartbeat time")
    result.setdefault("watch", {})[role] = c.watch_master()
    if role == "valve":
        c.valve_params(result)
        rpdo_entries = [(cia.OD_CONTROL_WORD, 0, 16), (cia.OD_SPOOL_SETPOINT, 1, 16)]
        trans = cia.TRANS_SYNC_EVERY if opts.rpdo_transmission == "sync" else 0xFF
        # the deadline is off while inactive: the cyclic path arms it at activation
        result["rpdo"] = c.pdo("rpdo", [rpdo_entries], trans, 0)
        choices = [[(cia.OD_STATUS_WORD, 0, 16), (cia.OD_SPOOL_ACTUAL, 1, 16)]]
    elif role == "position":
        choices = _position_choices(opts, n)
    else:
        channels = (1, 2) if role == "pressure" and opts.nodes.pressure2 is None else (1,)
        choices = _pressure_choices(opts, n, channels)
    lay = c.pdo("tpdo", choices, cia.TRANS_SYNC_EVERY, None)
    result["tpdo"][role] = lay
    if c.timer:
        result["timer"].add(role)
    if role == "position":
        key = next(k for k in lay.fields if k[0] in (cia.OD_POSITION_VALUE, cia.OD_POSITION_CH))
        result["position_key"] = key
        step_nm = opts.position_step_nm
        if step_nm is None:
            step_nm = float(n.read(cia.OD_POSITION_STEP, 1, "position measuring step [nm]"))
        result["position_step_m"] = step_nm * 1e-9
    elif role.startswith("pressure"):
        pv = [k for k in lay.fields if k[0] in (cia.OD_AI_PV_INT, cia.OD_AI_PV_INT16,
                                               cia.OD_AI_PV_REAL)]
        pv.sort(key=lambda k: k[1])
        want = 2 if role == "pressure" and opts.nodes.pressure2 is None else 1
        keys = [(role, k) for k in pv[:want]]
        scale = c.pressure_scale(tuple(k[1] for k in pv[:want]), pv[0][0])
        if role == "pressure":
            result["pressure_keys"] = keys + result.get("pressure_keys", [])[len(keys):]
            result["pressure_scale"] = scale + result.get("pressure_scale", [])[len(scale):]
        else:
            result["pressure_keys"] = result["pressure_keys"][:1] + keys
            result["pressure_scale"] = result["pressure_scale"][:1] + scale
