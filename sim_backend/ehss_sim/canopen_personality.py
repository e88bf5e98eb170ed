"""Vendor personalities of the CANopen emulator (``ehss-rt rig-emulator --profile canopen
--personality NAME[,NAME...]``): each one a behaviour a shipped device has and the
project's reference devices do not, after the vendor manuals named in docs/canopen.md.

A personality changes only what the devices do; the bus layout (one two-channel pressure
node or two one-channel nodes, the EDS files) is the config's, read by both ends.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class Personality:
    names: tuple[str, ...] = ("reference",)
    # valve: the state its fault reaction ends in from HOLD / ACTIVE (from DISABLED it is
    # always FAULT_DISABLED, Moog ACV TR8)
    fault_state: str = "disabled"
    # roles whose PDO mapping is fixed: a mapping write aborts 0x06010002 (read only)
    fixed_mapping: frozenset[str] = frozenset()
    # role -> event timer [ms] the device sends its TPDO on, as well as on SYNC
    timer_ms: dict[str, int] = field(default_factory=dict)
    timer_fixed: bool = False  # the event timer cannot be written (0x06010002)
    position_step_nm: int | None = None  # 0x6005:01 the device holds (EDS: 1000)
    pressure_decimals: int | None = None  # 0x6132:n the device holds (EDS: 3)
    no_rtr: bool = False  # a PDO COB-ID with bit 30 clear aborts 0x06090030
    # shipped EDS the devices are built from instead of the config's (the config must
    # name the same files: the master reads them too)
    eds: dict[str, str] = field(default_factory=dict)


_VARIANTS: dict[str, dict[str, object]] = {
    "reference": {},
    "fault-hold": {"fault_state": "hold"},
    "fixed-mapping": {"fixed_mapping": frozenset({"valve", "position", "pressure"})},
    "timer-sync": {"timer_ms": {"position": 10, "pressure": 10}},
    "timer-fixed": {"timer_ms": {"position": 10}, "timer_fixed": True},
    "position-2um": {"position_step_nm": 2000},
    "pressure-2dec": {"pressure_decimals": 2},
    "no-rtr": {"no_rtr": True},
    "position-6020": {"eds": {"position": "position-cia406-6020.eds"}},
    "pressure-1ch": {"eds": {"pressure": "pressure-cia404-1ch.eds",
                             "pressure2": "pressure-cia404-1ch.eds"}},
}
PERSONALITIES = tuple(_VARIANTS)


def personality(spec: str | list[str] | None) -> Personality:
    """``"fault-hold,no-rtr"`` (or a list) -> one Personality; unknown names are one clear
    ValueError listing the known ones."""
    names = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec or [])
             if n.strip()] or ["reference"]
    p = Personality(names=tuple(names))
    for n in names:
        if n not in _VARIANTS:
            raise ValueError(f"unknown personality {n!r}; known: {', '.join(PERSONALITIES)}")
        v = dict(_VARIANTS[n])
        if "eds" in v:
            v["eds"] = {**p.eds, **v["eds"]}  # type: ignore[dict-item]
        p = replace(p, **v)  # type: ignore[arg-type]
    return p
