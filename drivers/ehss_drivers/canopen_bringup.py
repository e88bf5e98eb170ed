"""Bring-up of the CANopen axis by the ``canopen`` library, the controller as NMT master:

1. every node's EDS/DCF is read (``canopen.import_od``) and the node added to a
   ``canopen.Network`` on our bus (a thread of ours feeds it the frames meanwhile);
2. NMT reset communication, wait for each node's boot-up (heartbeat consumer);
3. per node by SDO: device type 0x1000 (profile 408/406/404), identity 0x1018 against the
   config or the EDS, heartbeat producer time 0x1017, the PDO configuration (CiA 301
   procedure: COB-ID invalid, transmission type, mapping count 0, entries, count, COB-ID
   valid), the valve's device mode 0x6042 = bus and hold setpoint 0x6314, the scaling
   objects (0x6311, 0x6005, 0x6132);
4. the PDO maps are read back by the library (``PdoMap.read``) and turned into
   precompiled struct layouts: what the device really holds is what the 1 kHz path uses;
5. NMT start; the thread that fed the bus to the library ends (joined) and the bus is
   handed to the cyclic path.

Every failure is one ``RigError`` naming the node, the object and the SDO abort code. No
control word has been sent by then: the valve stays pre-operational and DISABLED.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from ehss_drivers import cia
from ehss_drivers.canopen_options import ROLES, CanopenRigOptions
from ehss_rt.rig import RigError

PROFILE = {"valve": cia.PROFILE_VALVE, "position": cia.PROFILE_POSITION,
           "pressure": cia.PROFILE_PRESSURE}


@dataclass
class Axis:
    """What the cyclic path needs, all read from the devices at bring-up."""

    node_ids: dict[str, int]
    rpdo: cia.PdoLayout  # valve: control word + spool setpoint
    tpdo: dict[str, cia.PdoLayout]  # valve: status + spool actual; position; pressure
    spool_reference: int = cia.SPOOL_FULL_SCALE  # 0x6311:01, increments that are 100 %
    position_step_m: float = 1e-6
    pressure_scale: tuple[float, float] = (1e5, 1e5)  # [Pa] per raw count, p1 and p2
    identity: dict[str, dict[str, int]] = field(default_factory=dict)


def _mapping(opts: CanopenRigOptions) -> dict[str, dict[str, list[tuple[int, int, int]]]]:
    """(index, subindex, bits) per PDO and role: the profile objects this axis maps."""
    pv = cia.OD_AI_PV_INT if opts.pressure_objects == "integer" else cia.OD_AI_PV_REAL
    return {
        "valve": {
            "rpdo": [(cia.OD_CONTROL_WORD, 0, 16), (cia.OD_SPOOL_SETPOINT, 1, 16)],
            "tpdo": [(cia.OD_STATUS_WORD, 0, 16), (cia.OD_SPOOL_ACTUAL, 1, 16)],
        },
        "position": {"tpdo": [(cia.OD_POSITION_VALUE, 0, 32)]},
        "pressure": {"tpdo": [(pv, 1, 32), (pv, 2, 32)]},
    }


class _Node:
    """One remote node during bring-up; every SDO access names itself in its error."""

    def __init__(self, role: str, node: canopen.RemoteNode, timeout: float) -> None:
        self.role, self.node = role, node
        node.sdo.RESPONSE_TIMEOUT = timeout
        node.sdo.MAX_RETRIES = 0

    def where(self) -> str:
        return f"{self.role} node {self.node.id}"

    def _fail(self, exc: Exception, verb: str, index: int, sub: int, what: str) -> RigError:
        obj = f"0x{index:04X}:{sub:02X} ({what})"
        if isinstance(exc, SdoAbortedError):
            return RigError("sdo_abort", f"{self.where()}: SDO abort 0x{exc.code:08X} "
                            f"({SdoAbortedError.CODES.get(exc.code, 'unknown code')}) "
                            f"{verb} {obj}; valve left disabled")
        if isinstance(exc, SdoCommunicationError):
            return RigError("node_missing", f"{self.where()}: no SDO answer {verb} {obj} "
                            f"({exc}); valve left disabled")
        return RigError("bringup", f"{self.where()}: {verb} {obj}: {type(exc).__name__}: "
                        f"{exc}; valve left disabled")

    def _var(self, index: int, sub: int) -> Any:
        obj = self.node.sdo[index]
        return obj if sub == 0 and not hasattr(obj, "__getitem__") else obj[sub]

    def read(self, index: int, sub: int, what: str) -> Any:
        try:
            return self._var(index, sub).raw
        except (SdoAbortedError, SdoCommunicationError, KeyError, ValueError) as exc:
            raise self._fail(exc, "reading", index, sub, what) from None

    def write(self, index: int, sub: int, value: Any, what: str) -> None:
        try:
            self._var(index, sub).raw = value
        except (SdoAbortedError, SdoCommunicationError, KeyError, ValueError) as exc:
            raise self._fail(exc, "writing", index, sub, what) from None

    def has(self, index: int, sub: int = 0) -> bool:
        od = self.node.object_dictionary
        if index not in od:
            return False
        obj = od[index]
        return sub == 0 or (hasattr(obj, "subindices") and sub in obj.subindices)

    # ------------------------------------------------------------------ checks
    def check_profile(self) -> None:
        want = PROFILE[self.role]
        got = int(self.read(cia.OD_DEVICE_TYPE, 0, "device type"))
        if got & 0xFFFF != want:
            raise RigError("wrong_identity", f"{self.where()}: device type 0x1000 = "
                           f"0x{got:08X}, profile {got & 0xFFFF}, expected CiA {want}; "
                           "valve left disabled")

    def check_identity(self, expect: dict[str, int | None]) -> dict[str, int]:
        names = ("vendor_id", "product_code", "revision", "serial")
        seen: dict[str, int] = {}
        for sub, name in enumerate(names, 1):
            seen[name] = int(self.read(cia.OD_IDENTITY, sub, f"identity {name}"))
        for name in names:
            want = expect.get(name)
            if want is not None and seen[name] != want:
                raise RigError(
                    "wrong_identity",
                    f"{self.where()}: identity 0x1018 {name} = 0x{seen[name]:08X}, expected "
                    f"0x{want:08X} (config or EDS); not the configured device, valve left "
                    "disabled",
                )
        return seen

    # ------------------------------------------------------------------ PDOs
    def configure_pdo(self, kind: str, entries: list[tuple[int, int, int]],
                      event_timer_ms: int | None = None) -> cia.PdoLayout:
        """CiA 301 PDO (re)configuration by SDO, then the library reads the map back."""
        com, mapi = (0x1400, 0x1600) if kind == "rpdo" else (0x1800, 0x1A00)
        name = f"{kind.upper()}1"
        comm: Any = self.node.object_dictionary[com]
        cob = int(comm[1].default) & 0x7FF  # the EDS's COB-ID ($NODEID resolved)
        self.write(com, 1, cob | cia.PDO_COB_INVALID, f"{name} COB-ID, disable")
        self.write(com, 2, cia.TRANS_SYNC_EVERY, f"{name} transmission type")
        if event_timer_ms is not None and self.has(com, 5):
            self.write(com, 5, event_timer_ms, f"{name} event timer (RPDO deadline)")
        self.write(mapi, 0, 0, f"{name} mapping count")
        for i, (index, sub, bits) in enumerate(entries, 1):
            self.write(mapi, i, cia.map_entry(index, sub, bits),
                       f"{name} mapping {i}: 0x{index:04X}:{sub:02X}")
        self.write(mapi, 0, len(entries), f"{name} mapping count")
        self.write(com, 1, cob, f"{name} COB-ID, enable")
        pdo = (self.node.rpdo if kind == "rpdo" else self.node.tpdo)[1]
        try:
            pdo.read()  # the library reads COB-ID, type and map back by SDO
        except (SdoAbortedError, SdoCommunicationError) as exc:
            raise self._fail(exc, "reading back", mapi, 0, f"{name} mapping") from None
        got = [(v.index, v.subindex, v.length) for v in pdo.map]
        if got != entries or not pdo.enabled or pdo.cob_id != cob:
            raise RigError("mapping_refused", f"{self.where()}: {name} reads back as COB-ID "
                           f"0x{pdo.cob_id or 0:X} enabled={pdo.enabled} map {got}, "
                           f"configured 0x{cob:X} {entries}; valve left disabled")
        try:
            return cia.layout_of(pdo)
        except ValueError as exc:
            raise RigError("mapping_refused", f"{self.where()}: {name}: {exc}") from None


def _on_bootup(ev: threading.Event) -> Callable[[int], None]:
    def seen(state: int) -> None:
        if state == cia.HB_BOOTUP:
            ev.set()

    return seen


def _wait_bootups(nodes: dict[str, _Node], network: canopen.Network, timeout: float) -> None:
    booted = {role: threading.Event() for role in nodes}
    for role, n in nodes.items():
        n.node.nmt.add_heartbeat_callback(_on_bootup(booted[role]))
    for n in nodes.values():
        n.node.nmt.send_command(cia.NMT_RESET_COMMUNICATION)
    for role, n in nodes.items():
        if not booted[role].wait(timeout):
            raise RigError("node_missing", f"{n.where()}: no boot-up within {timeout} s after "
                           "NMT reset communication (node missing, wrong node id or bit rate)")


def _start(nodes: dict[str, _Node], timeout: float) -> None:
    """NMT start, then (`timeout` > 0: heartbeats on) until each node's heartbeat says
    operational: one sent before the node took the command still says pre-operational,
    and the cyclic path would take it for a node that left operational."""
    up = {role: threading.Event() for role in nodes}
    for role, n in nodes.items():
        n.node.nmt.add_heartbeat_callback(_on_state(up[role], cia.HB_OPERATIONAL))
    for n in nodes.values():
        n.node.nmt.send_command(cia.NMT_START)
    for role, n in nodes.items():
        if timeout and not up[role].wait(timeout):
            raise RigError("nmt_start", f"{n.where()}: no operational heartbeat within "
                           f"{timeout} s after NMT start")


def _on_state(ev: threading.Event, want: int) -> Callable[[int], None]:
    def seen(state: int) -> None:
        if state == want:
            ev.set()

    return seen


class _Pump(threading.Thread):
    """Feeds the bus to the library during bring-up (``Network.notify``, the library's
    entry for a caller-owned bus). Joined without a timeout before the cyclic path
    starts, so no second reader can ever take a frame from it (a python-can Notifier is
    stopped with a timeout, and a reader left behind would steal TPDOs)."""

    def __init__(self, bus: can.BusABC, network: canopen.Network) -> None:
        super().__init__(name="canopen-bringup", daemon=True)
        self.bus, self.network = bus, network
        self.done = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while not self.done.is_set():
                msg = self.bus.recv(0.02)
                if msg is not None and not msg.is_error_frame and not msg.is_extended_id:
                    self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except BaseException as exc:  # reported by bring_up, never lost
            self.error = exc


def bring_up(bus: can.BusABC, opts: CanopenRigOptions) -> Axis:
    """Configure the three devices and start them; the library is done when this returns."""
    network = canopen.Network(bus)  # our bus; no notifier of the library's
    pump = _Pump(bus, network)
    pump.start()
    try:
        nodes: dict[str, _Node] = {}
        for role in ROLES:
            dev = opts.nodes.of(role)
            path = dev.eds_path(role)
            try:
                od = canopen.import_od(path, dev.node_id)
            except Exception as exc:  # the parser raises many types for a bad file
                raise RigError("bad_eds", f"{role} node {dev.node_id}: cannot read EDS/DCF "
                               f"{path}: {type(exc).__name__}: {exc}") from None
            nodes[role] = _Node(role, network.add_node(dev.node_id, od), opts.sdo_timeout_s)
        _wait_bootups(nodes, network, opts.bootup_timeout_s)
        axis = _configure(nodes, opts)
        _start(nodes, opts.bootup_timeout_s if opts.heartbeat_producer_ms else 0.0)
        return axis
    finally:
        pump.done.set()
        pump.join()  # the cyclic path is the bus' only reader from now on
        if pump.error is not None:
            raise RigError("bringup", f"bus read during bring-up: "
                           f"{type(pump.error).__name__}: {pump.error}") from None


def _configure(nodes: dict[str, _Node], opts: CanopenRigOptions) -> Axis:
    maps = _mapping(opts)
    identity: dict[str, dict[str, int]] = {}
    for role, n in nodes.items():
        n.check_profile()
        info = n.node.object_dictionary.device_information
        expect = opts.nodes.of(role).identity.model_dump()
        expect["vendor_id"] = expect["vendor_id"] if expect["vendor_id"] is not None else (
            info.vendor_number)
        expect["product_code"] = expect["product_code"] if expect["product_code"] is not None \
            else info.product_number
        identity[role] = n.check_identity(expect)
        n.write(cia.OD_HEARTBEAT_PRODUCER, 0, opts.heartbeat_producer_ms,
                "producer heartbeat time")
    valve, pos, prs = nodes["valve"], nodes["position"], nodes["pressure"]
    valve.write(cia.OD_DEVICE_MODE, 0, cia.DEVICE_MODE_BUS, "device mode = setpoint via bus")
    ref = cia.SPOOL_FULL_SCALE
    if valve.has(cia.OD_SPOOL_REFERENCE, 1):
        ref = int(valve.read(cia.OD_SPOOL_REFERENCE, 1, "spool reference value (100 %)"))
    if valve.has(cia.OD_SPOOL_HOLD_SETPOINT, 1):
        valve.write(cia.OD_SPOOL_HOLD_SETPOINT, 1, round(opts.hold_setpoint_pct / 100 * ref),
                    "spool hold setpoint")
    rpdo = valve.configure_pdo("rpdo", maps["valve"]["rpdo"], opts.rpdo_timeout_ms)
    tpdo = {role: nodes[role].configure_pdo("tpdo", maps[role]["tpdo"]) for role in ROLES}
    step_nm = opts.position_step_nm
    if step_nm is None:
        step_nm = float(pos.read(cia.OD_POSITION_STEP, 1, "position measuring step [nm]"))
    scale = (opts.pressure_unit_pa, opts.pressure_unit_pa)
    if opts.pressure_objects == "integer":
        scale = tuple(  # type: ignore[assignment]
            opts.pressure_unit_pa * 10.0 ** -int(prs.read(cia.OD_AI_DECIMALS, ch,
                                                          f"decimal digits PV {ch}"))
            for ch in (1, 2)
        )
    return Axis(
        node_ids={role: int(n.node.id or 0) for role, n in nodes.items()},
        rpdo=rpdo, tpdo=tpdo, spool_reference=ref, position_step_m=step_nm * 1e-9,
        pressure_scale=scale, identity=identity,
    )
