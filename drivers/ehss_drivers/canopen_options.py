"""``[rig.options]`` of the CANopen backend (``rig.backend = "canopen"``): the bus, the node
ids, the EDS/DCF of each device, the identity to expect, and the cyclic limits. The same
table is read by ``ehss-rt rig-emulator --profile canopen`` from the other end of the bus
(its own settings live in ``[rig.options.emulator]``).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ehss_drivers.options import UDP_MULTICAST_GROUP
from ehss_rt.config import ConfigError
from ehss_rt.errors import first_error

ROLES = ("valve", "position", "pressure")
_SHIPPED = {
    "valve": "valve-cia408.eds",
    "position": "position-cia406.eds",
    "pressure": "pressure-cia404.eds",
}


def shipped_eds(role: str) -> str:
    """Path of the EDS shipped for the emulated device of `role` (package data)."""
    return str(files("ehss_drivers") / "eds" / _SHIPPED[role])


class Identity(BaseModel):
    """Expected 0x1018 values; None = take them from the EDS [DeviceInfo] (revision and
    serial are checked only when given)."""

    model_config = ConfigDict(extra="forbid")

    vendor_id: int | None = Field(None, ge=0, le=0xFFFFFFFF)
    product_code: int | None = Field(None, ge=0, le=0xFFFFFFFF)
    revision: int | None = Field(None, ge=0, le=0xFFFFFFFF)
    serial: int | None = Field(None, ge=0, le=0xFFFFFFFF)


class Device(BaseModel):
    model_config = ConfigDict(extra="forbid")

    node_id: int = Field(ge=1, le=127)
    eds: str | None = Field(None, description="EDS/DCF path; default: the shipped emulated one")
    identity: Identity = Field(default_factory=Identity)

    def eds_path(self, role: str, base: Path | None = None) -> str:
        if self.eds is None:
            return shipped_eds(role)
        p = Path(self.eds)
        return str(p if p.is_absolute() or base is None else base / p)


class Devices(BaseModel):
    model_config = ConfigDict(extra="forbid")

    controller: int = Field(1, ge=1, le=127, description="this service's node id (NMT master)")
    valve: Device = Field(default_factory=lambda: Device(node_id=2))
    position: Device = Field(default_factory=lambda: Device(node_id=3))
    pressure: Device = Field(default_factory=lambda: Device(node_id=4))

    @model_validator(mode="after")
    def _distinct(self) -> Devices:
        ids = [self.controller, self.valve.node_id, self.position.node_id, self.pressure.node_id]
        if len(set(ids)) != len(ids):
            raise ValueError(f"node ids must differ, got {ids}")
        return self

    def of(self, role: str) -> Device:
        dev: Device = getattr(self, role)
        return dev


class CanopenRigOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    interface: str = Field("socketcan", description='python-can interface')
    channel: str = Field("can0", description='"can0" on a rig, "vcan0" in the vcan suite')
    bitrate: int = Field(1_000_000, ge=10_000, le=1_000_000, description="[bit/s]")
    bus_kwargs: dict[str, Any] = Field(default_factory=dict)
    check_udp_route: bool = Field(True, description="udp_multicast: only via lo (netns)")
    nodes: Devices = Field(default_factory=Devices)
    u_full_scale: float = Field(10.0, gt=0, description="valve input [V] that is 100 % spool")
    pressure_objects: Literal["integer", "real"] = Field(
        "integer", description="CiA 404 process value mapped: 0x9130 INTEGER32 with 0x6132 "
        "decimal digits, or 0x6130 REAL32"
    )
    pressure_unit_pa: float = Field(1e5, gt=0, description="[Pa] per process-value unit (bar)")
    position_step_nm: float | None = Field(
        None, gt=0, description="CiA 406 measuring step [nm]; default: read 0x6005:01"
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
    response_timeout: float = Field(0.6, gt=0, lt=1.0, description="TPDO wait, fraction of period")
    response_timeout_s: float | None = Field(None, gt=0, le=10.0, description="absolute [s]")
    stale_limit: int = Field(5, ge=1, description="stale periods in a row: a fault")
    reject_limit: int = Field(5, ge=1, description="rejected frames within reject_window ...")
    reject_window: int = Field(1000, ge=1, description="... periods: a fault")
    heartbeat_producer_ms: int = Field(100, ge=0, le=65535, description="0x1017 written to all")
    heartbeat_timeout_s: float = Field(0.5, ge=0, description="no heartbeat: a fault (0 = off)")
    own_heartbeat_s: float = Field(0.1, gt=0, description="this master's heartbeat period [s]")
    emulator: dict[str, Any] = Field(default_factory=dict, description="rig-emulator only")

    @model_validator(mode="after")
    def _udp_group(self) -> CanopenRigOptions:
        if self.interface == "udp_multicast" and self.channel in ("can0", "vcan0"):
            self.channel = UDP_MULTICAST_GROUP
        return self


def parse_canopen_options(options: dict[str, Any]) -> CanopenRigOptions:
    """Validate ``[rig.options]``; a bad key is one ConfigError naming it."""
    try:
        return CanopenRigOptions.model_validate(options)
    except ValidationError as exc:
        key, msg = first_error(exc, "rig.options")
        raise ConfigError(f"{key}: {msg}") from None
