"""Composition of ``ehss-rt rig-emulator --profile canopen``: the three CANopen devices
(CiA 408 valve, CiA 406 position, CiA 404 pressure) on the bus of ``[rig.options]`` of a
``rig.backend = "canopen"`` config, from the same EDS files the driver reads."""

from __future__ import annotations

from typing import Any

import can
from ehss_drivers.bus import open_bus
from ehss_drivers.canopen_options import parse_canopen_options, shipped_eds
from ehss_sim.canopen_emulator import CanopenEmulator, CanopenEmulatorOptions
from ehss_sim.canopen_personality import personality
from ehss_sim.plant import Plant
from pydantic import ValidationError

from ehss_rt.config import Config, ConfigError
from ehss_rt.errors import first_error


def canopen_emulator_options(
    config: Config, overrides: dict[str, Any] | None = None
) -> CanopenEmulatorOptions:
    opts = parse_canopen_options(config.rig.options)
    data = dict(opts.emulator)
    for key, value in (overrides or {}).items():
        if key in CanopenEmulatorOptions.model_fields and key != "faults":
            data[key] = value
        else:
            data.setdefault("faults", {})
            data["faults"] = {**data["faults"], key: value}
    try:
        eopts = CanopenEmulatorOptions.model_validate(data)
        personality(eopts.personality)
    except ValidationError as exc:
        key, msg = first_error(exc, "rig.options.emulator")
        raise ConfigError(f"{key}: {msg}") from None
    except ValueError as exc:
        raise ConfigError(f"rig.options.emulator.personality: {exc}") from None
    return eopts


def make_canopen_emulator(
    config: Config, overrides: dict[str, Any] | None = None, bus: can.BusABC | None = None
) -> CanopenEmulator:
    if config.rig.backend != "canopen":
        raise ConfigError(f"rig.backend: --profile canopen needs backend 'canopen', got "
                          f"{config.rig.backend!r}")
    opts = parse_canopen_options(config.rig.options)
    eopts = canopen_emulator_options(config, overrides)
    plant = Plant(config.plant, config.disturbance, config.sensor, seed=eopts.seed)
    nodes = opts.nodes
    persona = personality(eopts.personality)
    if "pressure2" in persona.eds and nodes.pressure2 is None:
        raise ConfigError("personality pressure-1ch: two one-channel pressure nodes need "
                          "[rig.options.nodes.pressure2] (node_id, eds = "
                          "\"pressure-cia404-1ch.eds\") in the config both ends read")
    eds = {role: shipped_eds(persona.eds[role]) if role in persona.eds
           else nodes.of(role).eds_path(role) for role in nodes.roles()}
    ids = {role: nodes.of(role).node_id for role in nodes.roles()}
    if bus is None:
        bus = open_bus(opts)
    return CanopenEmulator(bus, eds, ids, plant, eopts, period=config.loop.period,
                           u_full_scale=opts.u_full_scale)


def where(config: Config) -> str:
    """The bus and node ids, for the emulator's ready line."""
    co = parse_canopen_options(config.rig.options)
    n = co.nodes
    p2 = f", pressure2 node {n.pressure2.node_id}" if n.pressure2 is not None else ""
    return (f"{co.interface}:{co.channel} (profile canopen: valve node {n.valve.node_id}, "
            f"position node {n.position.node_id}, pressure node {n.pressure.node_id}{p2}")
