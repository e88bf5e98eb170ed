"""The axis' CAN frames, packed and unpacked with cantools from ``ehss.dbc``.

The DBC is the one description of every frame (layout, scaling, range). Its IDs are
CANopen-style COB-IDs for the default node ids (controller 1, valve 2, sensor 3): the
codec keeps each frame's function code (``id & 0x780``) and puts in the node ids from
``[rig.options.nodes]``. No bit is shifted by hand here.

Units on the Python side are SI (m, Pa, N, V); the bus carries mm, MPa, N and spool %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import can
import cantools
from cantools.database.can import Message as DbcMessage

DBC_PATH = Path(__file__).with_name("ehss.dbc")

# Kinds of frame the codec knows.
SYNC = "sync"
SETPOINT = "setpoint"
POSITION = "position"
PRESSURE = "pressure"
FORCE = "force"
HEARTBEAT = "heartbeat"
EMCY = "emcy"
SENSOR_KINDS = (POSITION, PRESSURE, FORCE)

ROLES = ("controller", "valve", "sensor")

# CANopen NMT states carried by the heartbeat (CiA 301).
NMT_BOOTUP = 0
NMT_STOPPED = 4
NMT_OPERATIONAL = 5
NMT_PREOPERATIONAL = 127

# CiA 301 emergency error codes used here.
EMCY_NO_ERROR = 0x0000
EMCY_GENERIC = 0x1000
EMCY_HARDWARE = 0x5000
EMCY_BUS_OFF_RECOVERED = 0x8140
EMCY_RPDO_TIMEOUT = 0x8250

# Sensor status bits (PositionStatus / PressureStatus / ForceStatus, see the DBC comments).
STATUS_TRANSDUCER_FAULT = 0x01
STATUS_OVER_RANGE = 0x02
STATUS_VALVE_FAILSAFE = 0x04

# Which DBC message describes each kind, and the name of its counter / status signals.
_LAYOUT: dict[str, tuple[str, str | None, str | None]] = {
    SYNC: ("SYNC", "SyncCounter", None),
    SETPOINT: ("ValveSetpoint", "SetpointCounter", None),
    POSITION: ("SensorPosition", "PositionCounter", "PositionStatus"),
    PRESSURE: ("SensorPressure", "PressureCounter", "PressureStatus"),
    FORCE: ("SensorForce", "ForceCounter", "ForceStatus"),
}

COUNTER_MODULO = 256  # 8-bit rolling counters


class FrameError(Exception):
    """A frame with a known ID that cannot be used; ``reason`` is length/decode/range."""

    def __init__(self, reason: str, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {reason}: {detail}")
        self.reason = reason
        self.kind = kind


@dataclass(frozen=True, slots=True)
class Decoded:
    kind: str
    role: str  # node role that sent it ("controller", "valve", "sensor")
    values: dict[str, float]


def load_dbc(path: str | Path = DBC_PATH) -> cantools.database.can.Database:
    db = cantools.database.load_file(str(path))
    assert isinstance(db, cantools.database.can.Database)  # a .dbc file loads as one
    return db


def _key(kind: str, role: str) -> str:
    """Per-node frames (heartbeat, EMCY) are keyed ``<kind>_<role>``, the others by kind."""
    return f"{kind}_{role}" if kind in (HEARTBEAT, EMCY) else kind


def _function_code(frame_id: int) -> int:
    return frame_id & 0x780


class FrameCodec:
    """Encode and decode the axis' frames for one set of node ids."""

    def __init__(
        self,
        controller: int = 1,
        valve: int = 2,
        sensor: int = 3,
        dbc_path: str | Path = DBC_PATH,
    ) -> None:
        nodes = {"controller": controller, "valve": valve, "sensor": sensor}
        for role, node in nodes.items():
            if not 1 <= node <= 127:
                raise ValueError(f"rig.options.nodes.{role}: node id {node} not in 1..127")
        if len(set(nodes.values())) != 3:
            raise ValueError(f"rig.options.nodes: node ids must differ, got {nodes}")
        self.nodes = nodes
        self.db = load_dbc(dbc_path)
        self._msg: dict[str, DbcMessage] = {}
        self.ids: dict[str, int] = {}
        # arbitration id -> (kind, role, DBC message)
        self._by_id: dict[int, tuple[str, str, DbcMessage]] = {}
        owner = {SYNC: "controller", SETPOINT: "valve", POSITION: "sensor",
                 PRESSURE: "sensor", FORCE: "sensor"}
        for kind, (name, _, _) in _LAYOUT.items():
            m = self.db.get_message_by_name(name)
            fid = m.frame_id if kind == SYNC else _function_code(m.frame_id) + nodes[owner[kind]]
            self._add(kind, owner[kind], m, fid)
        for role in ROLES:
            title = role.capitalize()
            hb = self.db.get_message_by_name(f"Heartbeat_{title}")
            self._add(HEARTBEAT, role, hb, _function_code(hb.frame_id) + nodes[role])
            em = self.db.get_message_by_name(f"EMCY_{title}")
            self._add(EMCY, role, em, _function_code(em.frame_id) + nodes[role])
        self.sync_id = self.ids[SYNC]
        self.setpoint_id = self.ids[SETPOINT]
        self.position_id = self.ids[POSITION]
        self.pressure_id = self.ids[PRESSURE]
        self.force_id = self.ids[FORCE]
        # Physical ranges, read once from the DBC: [min, max] per signal name and kind.
        self.limits: dict[tuple[str, str], tuple[float, float]] = {}
        for kind, role, m in self._by_id.values():
            for s in m.signals:
                lo = -math.inf if s.minimum is None else float(s.minimum)
                hi = math.inf if s.maximum is None else float(s.maximum)
                self.limits[(_key(kind, role), s.name)] = (lo, hi)

    def _add(self, kind: str, role: str, m: DbcMessage, fid: int) -> None:
        if fid in self._by_id:
            raise ValueError(f"rig.options.nodes: COB-ID 0x{fid:03X} used twice")
        self._by_id[fid] = (kind, role, m)
        key = _key(kind, role)
        self._msg[key] = m
        self.ids[key] = fid

    # ----------------------------------------------------------------- lookup
    def kind_of(self, arbitration_id: int) -> tuple[str, str] | None:
        """(kind, role) of a known ID, None for an ID this axis does not use."""
        entry = self._by_id.get(arbitration_id)
        return None if entry is None else (entry[0], entry[1])

    def message(self, key: str) -> DbcMessage:
        """The DBC message for a kind (or ``heartbeat_<role>`` / ``emcy_<role>``)."""
        return self._msg[key]

    def signal_range(self, kind: str, signal: str) -> tuple[float, float]:
        return self.limits[(kind, signal)]

    def clamp(self, kind: str, signal: str, value: float) -> tuple[float, bool]:
        """Saturate a physical value to its DBC range, as a real transducer would."""
        lo, hi = self.limits[(kind, signal)]
        if value < lo:
            return lo, True
        if value > hi:
            return hi, True
        return value, False

    # ----------------------------------------------------------------- encode
    def _frame(self, fid: int, m: DbcMessage, values: dict[str, Any]) -> can.Message:
        # strict=False: callers clamp to the DBC range first (cantools would raise).
        data = m.encode(values, strict=False)
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def sync(self, counter: int) -> can.Message:
        return self._frame(self.sync_id, self._msg[SYNC], {"SyncCounter": counter % 256})

    def setpoint(self, spool_pct: float, enable: bool, counter: int) -> can.Message:
        """Valve setpoint; spool_pct is clamped to +-100 % and NaN becomes null."""
        if not math.isfinite(spool_pct):
            spool_pct, enable = 0.0, False
        spool_pct, _ = self.clamp(SETPOINT, "SpoolCommand", spool_pct)
        return self._frame(
            self.setpoint_id,
            self._msg[SETPOINT],
            {"SpoolCommand": spool_pct, "Enable": int(enable), "SetpointCounter": counter % 256},
        )

    def position(self, x_m: float, counter: int, status: int = 0) -> can.Message:
        mm, over = self.clamp(POSITION, "Position", x_m * 1e3)
        status |= STATUS_OVER_RANGE if over else 0
        return self._frame(
            self.position_id,
            self._msg[POSITION],
            {"Position": mm, "PositionCounter": counter % 256, "PositionStatus": status},
        )

    def pressure(self, p1_pa: float, p2_pa: float, counter: int, status: int = 0) -> can.Message:
        p1, o1 = self.clamp(PRESSURE, "P1", p1_pa * 1e-6)
        p2, o2 = self.clamp(PRESSURE, "P2", p2_pa * 1e-6)
        status |= STATUS_OVER_RANGE if (o1 or o2) else 0
        return self._frame(
            self.pressure_id,
            self._msg[PRESSURE],
            {"P1": p1, "P2": p2, "PressureCounter": counter % 256, "PressureStatus": status},
        )

    def force(self, force_n: float, counter: int, status: int = 0) -> can.Message:
        f, over = self.clamp(FORCE, "Force", force_n)
        status |= STATUS_OVER_RANGE if over else 0
        return self._frame(
            self.force_id,
            self._msg[FORCE],
            {"Force": f, "ForceCounter": counter % 256, "ForceStatus": status},
        )

    def heartbeat(self, role: str, state: int = NMT_OPERATIONAL) -> can.Message:
        key = f"{HEARTBEAT}_{role}"
        return self._frame(self.ids[key], self._msg[key], {"NmtState": state})

    def emcy(self, role: str, code: int, register: int = 0, detail: int = 0) -> can.Message:
        key = f"{EMCY}_{role}"
        return self._frame(
            self.ids[key],
            self._msg[key],
            {"ErrorCode": code, "ErrorRegister": register, "ErrorDetail": detail},
        )

    # ----------------------------------------------------------------- decode
    def decode(self, msg: can.Message) -> Decoded | None:
        """Decode a frame; None for an unknown ID. Raises FrameError for a known ID with
        the wrong length, undecodable data or a value outside its DBC range."""
        entry = self._by_id.get(msg.arbitration_id)
        if entry is None or msg.is_extended_id or msg.is_remote_frame:
            return None
        kind, role, m = entry
        if msg.dlc != m.length or len(msg.data) != m.length:
            raise FrameError("length", kind, f"{len(msg.data)} bytes, DBC says {m.length}")
        try:
            # decode_choices=False: every signal decodes to a number
            values = cast(dict[str, float], m.decode(bytes(msg.data), decode_choices=False))
        except Exception as exc:  # cantools raises several types; all mean "undecodable"
            raise FrameError("decode", kind, str(exc)) from None
        key = _key(kind, role)
        for name, v in values.items():
            lo, hi = self.limits[(key, name)]
            if not (lo <= v <= hi):  # also catches NaN
                raise FrameError("range", kind, f"{name}={v} outside [{lo}, {hi}]")
        return Decoded(kind, role, values)


def counter_of(decoded: Decoded) -> int | None:
    """The rolling counter a decoded frame carries (None for heartbeat/EMCY)."""
    layout = _LAYOUT.get(decoded.kind)
    if layout is None or layout[1] is None:
        return None
    return int(decoded.values[layout[1]])


def status_of(decoded: Decoded) -> int:
    layout = _LAYOUT.get(decoded.kind)
    if layout is None or layout[2] is None:
        return 0
    return int(decoded.values[layout[2]])


# ------------------------------------------------------------------- bus load
def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one classic CAN frame with an 11-bit ID (incl. 3-bit IFS).

    47 fixed bits + 8 per data byte; stuffing applies to the 34 + 8n bits from SOF to
    the end of the CRC, worst case one stuff bit per 4 after the first.
    """
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


def bus_load(
    rate_hz: float = 1000.0,
    bitrate: int = 1_000_000,
    use_force: bool = False,
    heartbeat_hz: float = 10.0,
    worst_case_stuffing: bool = True,
    codec: FrameCodec | None = None,
) -> dict[str, float]:
    """Bus load of one axis: per period SYNC + setpoint + sensor frames, plus 3 heartbeats."""
    c = codec or FrameCodec()
    per_period = [SYNC, SETPOINT, POSITION, PRESSURE] + ([FORCE] if use_force else [])
    period_bits = sum(frame_bits(c.message(k).length, worst_case_stuffing) for k in per_period)
    hb_bits = sum(
        frame_bits(c.message(f"{HEARTBEAT}_{r}").length, worst_case_stuffing) for r in ROLES
    )
    bps = period_bits * rate_hz + hb_bits * heartbeat_hz
    return {
        "bits_per_period": period_bits,
        "bits_per_second": bps,
        "load": bps / bitrate,
        "busy_us_per_period": period_bits / bitrate * 1e6,
    }
