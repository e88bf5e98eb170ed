"""The CANopen objects the canopen backend uses: CiA 301 communication objects, the CiA 408
valve's device state machine, CiA 406 position and CiA 404 process values. Indices, bits and
scaling as vendors document them (sources and vendor differences: deploy/README.md, section
"CANopen objects used").

Also the one piece both ends need to run PDOs without the library in the 1 kHz path: a
struct layout built once from a PDO map the library read (``PdoLayout``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# ---------------------------------------------------------------- CiA 301
COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY = 0x080  # + node id
COB_TPDO1 = 0x180  # + node id
COB_RPDO1 = 0x200  # + node id
COB_SDO_TX = 0x580  # + node id (server -> client)
COB_SDO_RX = 0x600  # + node id (client -> server)
COB_HEARTBEAT = 0x700  # + node id

NMT_START, NMT_STOP, NMT_PRE_OPERATIONAL = 0x01, 0x02, 0x80
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = 0x81, 0x82
# heartbeat states
HB_BOOTUP, HB_STOPPED, HB_OPERATIONAL, HB_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
HB_NAMES = {0x00: "boot-up", 0x04: "stopped", 0x05: "operational", 0x7F: "pre-operational"}

OD_DEVICE_TYPE = 0x1000  # low 16 bits: device profile number
OD_ERROR_REGISTER = 0x1001  # UNSIGNED8, bit 0 generic error (CiA 301 7.5.2.2)
OD_ERROR_FIELD = 0x1003  # :01 UNSIGNED32 newest error, low 16 bits its EMCY code
OD_DEVICE_NAME = 0x1008  # VISIBLE_STRING (segmented SDO when > 4 bytes)
OD_CONSUMER_HEARTBEAT = 0x1016  # :n UNSIGNED32 node id << 16 | time [ms]
OD_HEARTBEAT_PRODUCER = 0x1017  # UNSIGNED16 [ms]
OD_IDENTITY = 0x1018  # 1 vendor-id, 2 product code, 3 revision, 4 serial
OD_ERROR_BEHAVIOUR = 0x1029  # :01 UNSIGNED8 on a communication error: 0 pre-op, 1 none
ERROR_BEHAVIOUR = {"pre-operational": 0, "no-change": 1, "stopped": 2}  # 0x1029:01 values
PDO_COB_INVALID = 0x80000000  # bit 31 of a PDO COB-ID: PDO not valid
PDO_NO_RTR = 0x40000000  # bit 30: no remote transmission request allowed
TRANS_SYNC_EVERY = 1  # transmission type 1: synchronous, every SYNC
TRANS_SYNC_MAX = 0xF0  # 1..240: synchronous; 254/255: event-driven (asynchronous)

EMCY_NO_ERROR = 0x0000
EMCY_RPDO_TIMEOUT = 0x8250  # CiA 301: "RPDO timeout"
EMCY_HEARTBEAT = 0x8130  # CiA 301: "life guard error or heartbeat error"
EMCY_DEVICE_SPECIFIC = 0xFF00

# ---------------------------------------------------------------- CiA 408 valve
PROFILE_VALVE, PROFILE_POSITION, PROFILE_PRESSURE = 408, 406, 404
OD_CONTROL_WORD = 0x6040  # UNSIGNED16, RPDO
OD_STATUS_WORD = 0x6041  # UNSIGNED16, TPDO
OD_DEVICE_MODE = 0x6042  # INTEGER8: 1 = setpoint via bus
OD_CONTROL_MODE = 0x6043  # INTEGER8: 1 spool open loop, 2 spool closed loop
OD_LOCAL = 0x604F  # INTEGER8: 1 = the local control word 0x4040 acts, not the bus
OD_SPOOL_SETPOINT = 0x6300  # :01 INTEGER16, RPDO
OD_SPOOL_ACTUAL = 0x6301  # :01 INTEGER16, TPDO
OD_SPOOL_REFERENCE = 0x6311  # :01 INTEGER16: the value that is 100 % (16384)
OD_SPOOL_HOLD_SETPOINT = 0x6314  # :01 INTEGER16: setpoint used in HOLD / FAULT_HOLD
DEVICE_MODE_BUS = 1
SPOOL_FULL_SCALE = 16384  # increments = 100 % spool stroke

# control word bits (low nibble "RMHD") and status word bits: same letters, same places
BIT_D, BIT_H, BIT_M, BIT_R = 0x01, 0x02, 0x04, 0x08
CW_DISABLED = BIT_D  # 0b0001
CW_HOLD = BIT_D | BIT_H  # 0b0011
CW_ACTIVE = BIT_D | BIT_H | BIT_M  # 0b0111 "device mode active"
CW_RESET_FAULT = BIT_R  # rising edge acknowledges a fault state
STATE_MASK = 0x0F
# status word RMHD -> state name (Moog ACV manual B99224-DV018-D-211, Figure 19)
VALVE_STATES = {
    0b1000: "INIT",
    0b1001: "DISABLED",
    0b1011: "HOLD",
    0b1111: "ACTIVE",
    0b0000: "NOT_READY/FAULT_INIT",
    0b0001: "FAULT_DISABLED",
    0b0011: "FAULT_HOLD",
    0b0111: "FAULT_REACTION",
}
SW_INIT, SW_DISABLED, SW_HOLD, SW_ACTIVE = 0b1000, 0b1001, 0b1011, 0b1111
SW_FAULT_DISABLED, SW_FAULT_HOLD, SW_FAULT_REACTION = 0b0001, 0b0011, 0b0111
SW_LOCAL = 0x10  # bit 4: the valve takes its local control word, not the bus


def valve_state(status_word: int) -> str:
    return VALVE_STATES.get(status_word & STATE_MASK, f"0x{status_word & STATE_MASK:X}")


def valve_faulted(status_word: int) -> bool:
    """R (ready) clear with any of D/H/M set is a fault state; 0000 is FAULT_INIT."""
    return not status_word & BIT_R


def reset_pattern(status_word: int) -> tuple[int, int]:
    """The two control words that leave the valve's fault state by its own transition
    (Moog ACV B99224-DV018-D-211 5.2.2.1: TR10 FAULT_DISABLED 0001 -> 1001, TR11
    FAULT_HOLD 0011 -> 1011, TR14 FAULT_INIT 0000 -> 1000): the state's MHD bits with R
    clear, then with R set (the rising edge)."""
    mhd = status_word & (BIT_D | BIT_H)  # FAULT_REACTION (0111) ends in FAULT_HOLD
    return mhd, mhd | BIT_R


# CiA 301 7.2.7.1 emergency error codes: the class is the high byte
EMCY_CLASSES = {
    0x10: "generic", 0x20: "current", 0x30: "voltage", 0x40: "temperature",
    0x50: "device hardware", 0x60: "device software", 0x70: "additional modules",
    0x80: "communication", 0x90: "external", 0xF0: "additional functions",
    0xFF: "device specific",
}
EMCY_CODES = {
    0x8100: "communication", 0x8110: "CAN overrun", 0x8120: "CAN error passive",
    0x8130: "heartbeat or life guard error", 0x8140: "recovered from bus off",
    0x8150: "CAN-ID collision", 0x8210: "PDO not processed (length)",
    0x8220: "PDO length exceeded", 0x8240: "unexpected SYNC length", 0x8250: "RPDO timeout",
}


def emcy_text(code: int) -> str:
    """0x8250 -> "0x8250 RPDO timeout"; unknown codes by their class (CiA 301 Table 21)."""
    name = EMCY_CODES.get(code) or EMCY_CLASSES.get(code >> 8) or EMCY_CLASSES.get(
        (code >> 8) & 0xF0, "unknown class")
    return f"0x{code:04X} {name}"


def communication_error(code: int) -> bool:
    """An EMCY code of class 0x81xx/0x82xx: what a master's absence causes (RPDO timeout,
    heartbeat consumer), as opposed to a device or process fault."""
    return code >> 8 in (0x81, 0x82)


# ---------------------------------------------------------------- CiA 406 / CiA 404
OD_POSITION_VALUE = 0x6004  # INTEGER32 (linear) in measuring steps
OD_POSITION_CH = 0x6020  # :01 INTEGER32 position value of channel 1 (linear, per channel)
OD_POSITION_STEP = 0x6005  # :01 UNSIGNED32 position measuring step [nm]
OD_AI_PV_REAL = 0x6130  # :n REAL32 process value in the unit of 0x6131
OD_AI_UNIT = 0x6131  # :n UNSIGNED32 CiA 303-2 unit/prefix code
OD_AI_DECIMALS = 0x6132  # :n UNSIGNED8 decimal digits of the INTEGER process value
OD_AI_PV_INT = 0x9130  # :n INTEGER32 process value, 0x6132 decimal digits
OD_AI_PV_INT16 = 0x7130  # :n INTEGER16 process value, 0x6132 decimal digits
PRESSURE_OBJECTS = {"integer": (OD_AI_PV_INT, 32), "real": (OD_AI_PV_REAL, 32),
                    "integer16": (OD_AI_PV_INT16, 16)}
# CiA 303-2 physical units (0x6131 byte 2) and prefixes (byte 3, signed power of ten)
UNIT_PASCAL, UNIT_BAR = 0x22, 0x4E


def unit_pa(code: int) -> float | None:
    """[Pa] per process-value unit of a 0x6131 code (CiA 303-2: unit byte 2, prefix byte 3
    as a signed power of ten), None for a unit that is not a pressure."""
    unit, prefix = (code >> 16) & 0xFF, (code >> 24) & 0xFF
    base = {UNIT_PASCAL: 1.0, UNIT_BAR: 1e5}.get(unit)
    if base is None:
        return None
    return base * 10.0 ** (prefix - 256 if prefix > 127 else prefix)


# ---------------------------------------------------------------- PDO layouts
_FMT = {  # CiA 301 data type code -> struct format character
    0x01: "?", 0x02: "b", 0x03: "h", 0x04: "i", 0x05: "B", 0x06: "H", 0x07: "I",
    0x08: "f", 0x11: "d", 0x15: "q", 0x1B: "Q",
}


@dataclass(frozen=True)
class PdoLayout:
    """A PDO's bytes as one precompiled ``struct.Struct`` (little endian, CiA 301), built
    once from the map; ``fields[(index, subindex)]`` is the position in the unpacked tuple."""

    cob_id: int
    codec: struct.Struct
    fields: dict[tuple[int, int], int]

    @property
    def size(self) -> int:
        return self.codec.size

    def slot(self, index: int, subindex: int = 0) -> int:
        """Position of a mapped object (KeyError if the map does not hold it)."""
        return self.fields[(index, subindex)]


def layout_of(pdo_map: object) -> PdoLayout:
    """PdoLayout of a canopen ``PdoMap`` after ``read()``: its COB-ID and mapped variables.
    Byte-aligned whole-type entries only (what CiA 408/406/404 devices map)."""
    fmt = "<"
    fields: dict[tuple[int, int], int] = {}
    for i, var in enumerate(pdo_map.map):  # type: ignore[attr-defined]
        ch = _FMT.get(var.od.data_type)
        if ch is None or var.length != 8 * struct.calcsize(ch) or var.offset % 8:
            raise ValueError(
                f"0x{var.index:04X}:{var.subindex:02X} ({var.length} bits at bit {var.offset}) "
                "is not a whole, byte-aligned number"
            )
        fmt += ch
        fields[(var.index, var.subindex)] = i
    return PdoLayout(int(pdo_map.cob_id), struct.Struct(fmt), fields)  # type: ignore[attr-defined]


def map_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (CiA 301): index << 16 | subindex << 8 | length in bits."""
    return index << 16 | subindex << 8 | bits
