"""The one TOML configuration shared by `ehss-rt serve`, the offline studies and the CAN
rig emulator. Each section's schema lives with the module that uses it; this module only
assembles them and turns a validation failure into one message naming the key.

A real rig changes ``[rig]``; ``[plant]``, ``[disturbance]`` and ``[sensor]`` describe the
simulated "true" plant and are read only by simulated backends and studies.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ehss_rt.blackbox import BlackBoxConfig
from ehss_rt.channel.config import ChannelConfig
from ehss_rt.controllers import ControllerConfig
from ehss_rt.controllers.tuned import merge_fragment
from ehss_rt.errors import first_error
from ehss_rt.loop import LoopConfig
from ehss_rt.model import HydraulicParams
from ehss_rt.reference import ReferenceConfig
from ehss_rt.rig import RigConfig
from ehss_rt.scenario import DisturbanceConfig, PlantConfig, SensorConfig
from ehss_rt.supervisor import SupervisorConfig


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the key."""


class Config(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rig: RigConfig = Field(default_factory=RigConfig)
    plant: PlantConfig = Field(default_factory=PlantConfig)  # the "true" simulated plant
    nominal: HydraulicParams = Field(default_factory=HydraulicParams)  # controller's model
    disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    loop: LoopConfig = Field(default_factory=LoopConfig)
    supervisor: SupervisorConfig = Field(default_factory=SupervisorConfig)
    channel: ChannelConfig = Field(default_factory=ChannelConfig)
    blackbox: BlackBoxConfig = Field(default_factory=BlackBoxConfig)  # fault files


def _first_error(exc: ValidationError) -> str:
    key, msg = first_error(exc)
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{key or '<top>'}: {msg}{more}"


def config_from_dict(data: dict[str, Any], source: str = "<config>") -> Config:
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_first_error(exc)}") from None


def load_config(path: str | Path | None) -> Config:
    """Read and validate a TOML file; None gives the defaults (the simulated rig)."""
    if path is None:
        return Config()
    p = Path(path)
    return config_from_dict(merge_fragment(read_toml(p), p), str(p))  # + tuned gains


def read_toml(p: Path) -> dict[str, Any]:
    """A TOML file's data, or one ConfigError saying what is wrong with the file (never
    a traceback: missing, a directory, unreadable, not UTF-8, empty, not TOML)."""
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, not a TOML file") from None
    except PermissionError:
        raise ConfigError(f"{p}: not readable (permission denied)") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(f"{p}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line "
                          f"{line}); TOML files are UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    if not data:
        raise ConfigError(f"{p}: empty (no keys, no sections); leave out --config for the "
                          "built-in defaults (the simulated rig)")
    return data
