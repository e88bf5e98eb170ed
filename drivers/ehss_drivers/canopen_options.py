"""``[rig.options]`` of the CANopen backend (``rig.backend = "canopen"``): the bus, the node
ids, the EDS/DCF of each device, the identity to expect, and the cyclic limits. The same
table is read by ``ehss-rt rig-emulator --profile canopen`` from the other end of the bus
(its own settings live in ``[rig.options.emulator]``).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ehss_drivers.options import BusOptions, validate_options

ROLES = ("valve", "position", "pressure")
ALL_ROLES = (*ROLES, "pressure2")
_SHIPPED = {
    "valve": "valve-cia408.eds",
    "position": "position-cia406.eds",
    "pressure": "pressure-cia404.eds",
    "pressure2": "pressure-cia404-1ch.eds",
}


def shipped_eds(role_or_name: str) -> str:
    """Path of a shipped EDS (package data): by role (the emulated device of that role)
    or by file name (``position-cia406-6020.eds``)."""
    name = _SHIPPED.get(role_or_name, role_or_name)
    return str(files("ehss_drivers") / "eds" / name)


class Identity(BaseModel):
    """Expected 0x1018 values; None = take them from the EDS [DeviceInfo] (revision and
    serial are checked only when given)."""

    model_config = ConfigDict(extra="forbid")

    vendor_id: int | None = Field(None, ge=0, le=0xFFFFFFFF, description="0x1018:01")
    product_code: int | None = Field(None, ge=0, le=0xFFFFFFFF, description="0x1018:02")
    revision: int | None = Field(None, ge=0, le=0xFFFFFFFF, description="0x1018:03")
    serial: int | None = Field(None, ge=0, le=0xFFFFFFFF, description="0x1018:04")


class Device(BaseModel):
    model_config = ConfigDict(extra="forbid")

    node_id: int = Field(ge=1, le=127, description="the device's CANopen node id")
    eds: str | None = Field(None, description="EDS/DCF path; default: the shipped emulated one")
    identity: Identity = Field(default_factory=Identity)

    def eds_path(self, role: str, base: Path | None = None) -> str:
        """The configured file; a bare name of a shipped EDS is the shipped file."""
        if self.eds is None:
            return shipped_eds(role)
        p = Path(self.eds)
        if p.name == self.eds and not (base or Path()).joinpath(p).exists() \
                and Path(shipped_eds(self.eds)).exists():
            return shipped_eds(self.eds)
        return str(p if p.is_absolute() or base is None else base / p)


class Devices(BaseModel):
    model_config = ConfigDict(extra="forbid")

    controller: int = Field(1, ge=1, le=127, description="this service's node id (NMT master)")
    valve: Device = Field(default_factory=lambda: Device(node_id=2))
    position: Device = Field(default_factory=lambda: Device(node_id=3))
    pressure: Device = Field(default_factory=lambda: Device(node_id=4))
    pressure2: Device | None = Field(
        None, description="a second one-channel pressure transmitter: p1 is channel 1 of "
        "`pressure`, p2 channel 1 of this node; unset: `pressure` has both channels")

    @model_validator(mode="after")
    def _distinct(self) -> Devices:
        ids = [self.controller, *(self.of(r).node_id for r in self.roles())]
        if len(set(ids)) != len(ids):
            raise ValueError(f"node ids must differ, got {ids}")
        return self

    def roles(self) -> tuple[str, ...]:
        return ALL_ROLES if self.pressure2 is not None else ROLES

    def of(self, role: str) -> Device:
        dev: Device = getattr(self, role)
        return dev


class CanopenRigOptions(BusOptions):
    nodes: Devices = Field(default_factory=Devices)
    pressure_objects: Literal["integer", "real", "integer16"] | None = Field(
        None, description="CiA 404 process value: 0x9130 INTEGER32 or 0x7130 INTEGER16 with "
        "0x6132 decimal digits, or 0x6130 REAL32; default: the one the device maps, else "
        "the first of 0x9130, 0x7130, 0x6130 its EDS has"
    )
    pressure_unit_pa: float | None = Field(
        None, gt=0, description="[Pa] per process-value unit; default: from the unit code "
        "in 0x6131 (CiA 303-2: bar, Pa with prefix), bar when the device has no 0x6131"
    )
    position_object: Literal["0x6004", "0x6020"] | None = Field(
        None, description="CiA 406 position value: 0x6004 or 0x6020:01 (per channel); "
        "default: the one the device maps, else the first its EDS has"
    )
    position_step_nm: float | None = Field(
        None, gt=0, description="CiA 406 measuring step [nm]; default: read 0x6005:01"
    )
    control_mode: int = Field(
        2, ge=1, le=127, description="valve 0x6043 written and read back: 2 = spool position "
        "closed loop (the spool setpoint 0x6300 this axis sends); a valve in p/Q mode would "
        "take 0x6300 differently"
    )
    rpdo_transmission: Literal["sync", "async"] = Field(
        "sync", description="valve RPDO: sync = transmission type 1 (applied at the next "
        "SYNC), async = 255 (applied on receipt)"
    )
    start_fault_clear: Literal["never", "communication", "any"] = Field(
        "communication", description="a valve found in a fault state at start: never "
        "cleared, cleared when its newest error (0x1003:01) is a communication error "
        "(0x81xx/0x82xx: RPDO timeout, heartbeat: what a stopped master leaves), or always"
    )
    fault_reaction: Literal["hold", "disabled"] = Field(
        "hold", description="valve state on a fault: HOLD (its hold setpoint 0x6314) or "
        "DISABLED (its hydraulic fail-safe position)"
    )
    hold_setpoint_pct: float = Field(0.0, ge=-100, le=100, description="0x6314 written at open")
    sdo_timeout_s: float = Field(0.5, gt=0, le=10, description="SDO response timeout [s]")
    bootup_timeout_s: float = Field(5.0, gt=0, le=60, description="wait for boot-up [s]")
    dsm_timeout_s: float = Field(0.5, gt=0, le=10, description="valve state walk limit [s]")
    rpdo_timeout_ms: int = Field(
        100, ge=0, le=65535, description="valve RPDO deadline (0x1400:05): no setpoint for this "
        "long and the valve faults to its fail-safe position (0 = off)"
    )
    heartbeat_producer_ms: int = Field(100, ge=0, le=65535, description="0x1017 written to all")
    own_heartbeat_s: float = Field(0.1, gt=0, description="this master's heartbeat period [s]")
    consumer_heartbeat_ms: int = Field(
        500, ge=0, le=65535, description="0x1016:01 written to every node that has it: the "
        "device watches this master's heartbeat and, when it stops for this long (a crash "
        "of the service), takes its error behaviour 0x1029 and, the valve, its fault "
        "reaction; 0 = not watched. Must exceed own_heartbeat_s; the default is the "
        "service's own heartbeat_timeout_s default: the devices judge us as we judge them"
    )
    error_behaviour: Literal["pre-operational", "no-change", "stopped"] = Field(
        "pre-operational", description="0x1029:01 (communication error, e.g. our heartbeat "
        "lost) written where the device has it: its NMT state afterwards (CiA 301 values "
        "0, 1, 2)"
    )
    consumer_heartbeat_required: list[Literal["valve", "position", "pressure", "pressure2"]] = \
        Field(default_factory=list, description="roles that must have 0x1016 (bring-up "
              "fails otherwise); others without it are said in the bring-up log")

    @model_validator(mode="after")
    def _consumer_after_producer(self) -> CanopenRigOptions:
        if self.consumer_heartbeat_ms and self.consumer_heartbeat_ms <= 1000 * self.own_heartbeat_s:
            raise ValueError(f"consumer_heartbeat_ms = {self.consumer_heartbeat_ms} must "
                             f"exceed this master's heartbeat period own_heartbeat_s = "
                             f"{self.own_heartbeat_s} s (3 periods are usual)")
        if self.consumer_heartbeat_required and not self.consumer_heartbeat_ms:
            raise ValueError("consumer_heartbeat_required needs consumer_heartbeat_ms > 0")
        return self


def parse_canopen_options(options: dict[str, Any]) -> CanopenRigOptions:
    return validate_options(CanopenRigOptions, options)
