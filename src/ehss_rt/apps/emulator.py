"""`ehss-rt rig-emulator --config FILE [fault flags]`: the simulated plant behind the CAN
frames, in its own process, on the bus named by ``[rig.options]`` (the service's own
config: both ends read the same bus and node ids).

Fault flags override ``[rig.options.emulator.faults]``:
  --drop 0.01 --delay-s 0.002 --freeze position --faults-after-s 2
  --stop-heartbeat-after-s 5 --die-after-s 5
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import sys
from typing import Any

import can
from ehss_drivers.bus import open_bus
from ehss_drivers.frames import FrameCodec
from ehss_drivers.options import parse_options
from ehss_sim.can_emulator import CanEmulator, EmulatorOptions
from ehss_sim.plant import Plant
from pydantic import ValidationError

from ehss_rt.config import Config, ConfigError, load_config
from ehss_rt.errors import first_error
from ehss_rt.rig import RigError

_FAULT_FLAGS = {
    "drop": "drop_fraction",
    "delay_s": "delay_s",
    "freeze": "freeze",
    "faults_after_s": "faults_after_s",
    "stop_heartbeat_after_s": "stop_heartbeat_after_s",
    "die_after_s": "die_after_s",
    "stuck_u": "stuck_u",
}


def emulator_options(
    config: Config, fault_overrides: dict[str, Any] | None = None
) -> EmulatorOptions:
    opts = parse_options(config.rig.options)
    data = dict(opts.emulator)
    if fault_overrides:
        data["faults"] = {**data.get("faults", {}), **fault_overrides}
    try:
        return EmulatorOptions.model_validate(data)
    except ValidationError as exc:
        key, msg = first_error(exc, "rig.options.emulator")
        raise ConfigError(f"{key}: {msg}") from None


def make_emulator(
    config: Config,
    fault_overrides: dict[str, Any] | None = None,
    bus: can.BusABC | None = None,
) -> CanEmulator:
    """Wire plant + codec + bus from the service config (the composition root's job)."""
    if config.rig.backend != "can":
        raise ConfigError(f"rig.backend: the rig emulator needs backend 'can', got "
                          f"{config.rig.backend!r}")
    opts = parse_options(config.rig.options)
    eopts = emulator_options(config, fault_overrides)
    codec = FrameCodec(opts.nodes.controller, opts.nodes.valve, opts.nodes.sensor)
    plant = Plant(config.plant, config.disturbance, config.sensor, seed=eopts.seed)
    if bus is None:
        bus = open_bus(opts)
    return CanEmulator(
        bus,
        codec,
        plant,
        eopts,
        period=config.loop.period,
        use_force=opts.use_force,
        u_full_scale=opts.u_full_scale,
    )


def _sched_fifo(prio: int) -> None:
    """Real-time priority for the emulator process; refused is reported, not fatal."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (OSError, AttributeError) as exc:
        print(f"rig-emulator: SCHED_FIFO {prio} refused: {exc}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    overrides = {
        key: getattr(args, flag) for flag, key in _FAULT_FLAGS.items()
        if getattr(args, flag) is not None
    }
    profile = args.profile or ("canopen" if config.rig.backend == "canopen" else "dbc")
    try:
        if profile == "canopen":
            from ehss_rt.apps.emulator_canopen import make_canopen_emulator, where

            for flag in ("wrong_identity", "refuse_mapping", "valve_fault_after_s",
                         "initial_valve_state", "valve_local", "personality"):
                if getattr(args, flag, None) is not None:
                    overrides[flag] = getattr(args, flag)
            emu: CanEmulator = make_canopen_emulator(config, overrides)
            ready = where(config)
        else:
            emu = make_emulator(config, overrides)
            opts = parse_options(config.rig.options)
            ready = (f"{opts.interface}:{opts.channel} (valve node {opts.nodes.valve}, "
                     f"sensor node {opts.nodes.sensor}")
    except RigError as exc:
        print(f"ehss-rt rig-emulator: {exc.message}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: object) -> None:
        emu.stop()

    if emu.opts.sched_fifo:
        _sched_fifo(emu.opts.sched_fifo)
    def _device_fault(signum: int, frame: object) -> None:
        fault_now = getattr(emu, "device_fault_now", None)
        if fault_now is None:
            print("rig-emulator: SIGUSR1 ignored: the dbc profile has no device fault",
                  file=sys.stderr)
        else:
            fault_now()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    # faults on demand, for tests that inject once they are ready (not at a fixed time)
    signal.signal(signal.SIGUSR1, _device_fault)
    signal.signal(signal.SIGUSR2, lambda signum, frame: emu.stop_heartbeats_now())
    print(
        f"rig-emulator: ready on {ready}, time {emu.opts.time})",
        file=sys.stderr,
        flush=True,
    )
    # everything alive now (modules, plant, codec) leaves the collector's scans: a full
    # collection would otherwise stall the answers to SYNC (tens of ms on a slow CPU)
    gc.collect()
    gc.freeze()
    try:
        emu.run(args.seconds)
    finally:
        emu.bus.shutdown()
    if args.stats:
        print(json.dumps(emu.stats()), flush=True)
    return 0
