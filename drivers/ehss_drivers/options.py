"""``[rig.options]`` of the CAN backend: which bus, the node ids, and the rejection and
heartbeat limits (freshness limits are the supervisor's: ``[supervisor]``). The same
table is read by ``ehss-rt rig-emulator`` (it sits on the other end of the same bus),
whose own settings live in ``[rig.options.emulator]``.
"""

from __future__ import annotations

from typing import Any, Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ehss_rt.config import ConfigError
from ehss_rt.errors import first_error

# The IPv4 group of the project's udp_multicast bus. IPv6 default groups did not loop back
# over `lo` in a network namespace (measured on the development VMs).
UDP_MULTICAST_GROUP = "239.74.163.2"


class NodeIds(BaseModel):
    model_config = ConfigDict(extra="forbid")

    controller: int = Field(1, ge=1, le=127, description="this service's node id")
    valve: int = Field(2, ge=1, le=127, description="valve node id (setpoint RPDO)")
    sensor: int = Field(3, ge=1, le=127, description="sensor node id (position/pressure TPDOs)")

    @model_validator(mode="after")
    def _distinct(self) -> NodeIds:
        if len({self.controller, self.valve, self.sensor}) != 3:
            raise ValueError("node ids must differ")
        return self


class BusOptions(BaseModel):
    """The fields every CAN backend's ``[rig.options]`` has: the bus, the valve's scale,
    the per-period wait and the rejection/heartbeat limits."""

    model_config = ConfigDict(extra="forbid")

    interface: str = Field(
        "socketcan", description='python-can interface: "socketcan", "udp_multicast", "virtual"'
    )
    channel: str = Field(
        "can0", description='"can0" on a rig, "vcan0" in the vcan suite, the group for udp'
    )
    bitrate: int = Field(
        1_000_000, ge=10_000, le=1_000_000, description="bit rate [bit/s]; checked on socketcan"
    )
    bus_kwargs: dict[str, Any] = Field(
        default_factory=dict, description="extra keyword arguments for can.Bus (e.g. port)"
    )
    check_udp_route: bool = Field(
        True, description="udp_multicast: refuse unless the group routes via lo (private netns)"
    )
    u_full_scale: float = Field(10.0, gt=0, description="valve input [V] that is 100 % spool")
    response_timeout: float = Field(
        0.6, gt=0, lt=1.0, description="wait for the sensor frames, as a fraction of a period"
    )
    response_timeout_s: float | None = Field(
        None, gt=0, le=10.0, description="absolute wait [s]; overrides response_timeout "
        "(lock-step runs on a slow CPU)"
    )
    reject_limit: int = Field(5, ge=1, description="rejected frames within reject_window ...")
    reject_window: int = Field(1000, ge=1, description="... periods: a fault")
    heartbeat_timeout_s: float = Field(
        0.5, ge=0, description="no valve/sensor heartbeat for this long: a fault (0 = off)"
    )
    emulator: dict[str, Any] = Field(
        default_factory=dict, description="read only by `ehss-rt rig-emulator`"
    )

    @model_validator(mode="after")
    def _udp_group(self) -> Self:
        if self.interface == "udp_multicast" and self.channel in ("can0", "vcan0"):
            self.channel = UDP_MULTICAST_GROUP  # a CAN channel name means "the default"
        return self


class CanRigOptions(BusOptions):
    nodes: NodeIds = Field(default_factory=NodeIds)
    use_force: bool = Field(False, description="the sensor node sends the load-force frame")
    bus_error_limit: int = Field(5, ge=1, description="bus errors within reject_window: a fault")
    late_window: int = Field(
        8, ge=1, le=64, description="a counter up to this many SYNCs old is late, older is bad"
    )
    heartbeat_period_s: float = Field(0.1, gt=0, description="own heartbeat period [s]")


Opts = TypeVar("Opts", bound=BusOptions)


def validate_options(model: type[Opts], options: dict[str, Any]) -> Opts:
    """Validate ``[rig.options]`` as `model`; a bad key is one ConfigError naming it."""
    if "stale_limit" in options:  # the supervisor alone judges freshness
        raise ConfigError(
            "rig.options.stale_limit: not a driver option: freshness is the supervisor's; "
            "set [supervisor] max_stale_periods (stale periods in a row tolerated) and "
            "startup_grace_s instead"
        )
    try:
        return model.model_validate(options)
    except ValidationError as exc:
        key, msg = first_error(exc, "rig.options")
        raise ConfigError(f"{key}: {msg}") from None


def parse_options(options: dict[str, Any]) -> CanRigOptions:
    return validate_options(CanRigOptions, options)
