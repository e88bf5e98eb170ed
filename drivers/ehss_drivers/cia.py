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
OD_HEARTBEAT_PRODUCER = 0x1017  # UNSIGNED16 [ms]
OD_IDENTITY = 0x1018  # 1 vendor-id, 2 product code, 3 revision, 4 serial
PDO_COB_INVALID = 0x80000000  # bit 31 of a PDO COB-ID: PDO not valid
TRANS_SYNC_EVERY = 1  # transmission type 1: synchronous, every SYNC

EMCY_NO_ERROR = 0x0000
EMCY_RPDO_TIMEOUT = 0x8250  # CiA 301: "RPDO timeout"
EMCY_DEVICE_SPECIFIC = 0xFF00

# ---------------------------------------------------------------- CiA 408 valve
PROFILE_VALVE, PROFILE_POSITION, PROFILE_PRESSURE = 408, 406, 404
OD_CONTROL_WORD = 0x6040  # UNSIGNED16, RPDO
OD_STATUS_WORD = 0x6041  # UNSIGNED16, TPDO
OD_DEVICE_MODE = 0x6042  # INTEGER8: 1 = setpoint via bus
OD_CONTROL_MODE = 0x6043  # INTEGER8: 1 spool open loop, 2 spool closed loop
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


# ---------------------------------------------------------------- CiA 406 / CiA 404
OD_POSITION_VALUE = 0x6004  # INTEGER32 (linear) in measuring steps
OD_POSITION_STEP = 0x6005  # :01 UNSIGNED32 position measuring step [nm]
OD_AI_PV_REAL = 0x6130  # :n REAL32 process value in the unit of 0x6131
OD_AI_UNIT = 0x6131  # :n UNSIGNED32 CiA 303-2 unit/prefix code
OD_AI_DECIMALS = 0x6132  # :n UNSIGNED8 decimal digits of the INTEGER process value
OD_AI_PV_INT = 0x9130  # :n INTEGER32 process value, 0x6132 decimal digits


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
