"""The CANopen axis' bus load for ``ehss-rt bench can --profile canopen``, from the frames
one period really puts on the wire (the PDO sizes of the configured mapping, the same
bit count per frame as the DBC path: ehss_drivers.frames.frame_bits)."""

from __future__ import annotations

from typing import Any

from ehss_drivers.canopen_options import parse_canopen_options
from ehss_drivers.frames import frame_bits

# data bytes per period: SYNC (no counter), valve RPDO1 (control word 2 + setpoint 2),
# valve TPDO1 (status word 2 + actual value 2), position TPDO1 (INTEGER32), pressure
# TPDO1 (2 x INTEGER32 or REAL32)
PERIOD_FRAMES = {"SYNC": 0, "valve RPDO1": 4, "valve TPDO1": 4, "position TPDO1": 4,
                 "pressure TPDO1": 8}


def canopen_bus_load(config: dict[str, Any], rate_hz: float,
                     bitrate: int = 1_000_000) -> dict[str, Any]:
    opts = parse_canopen_options(config.get("rig", {}).get("options", {}))
    hb_hz = 1000.0 / opts.heartbeat_producer_ms if opts.heartbeat_producer_ms else 0.0
    frames = dict(PERIOD_FRAMES)
    if opts.nodes.pressure2 is not None:  # two one-channel nodes, as shipped: PV + status
        del frames["pressure TPDO1"]
        frames["pressure TPDO1"] = frames["pressure2 TPDO1"] = 5
    n_nodes = len(opts.nodes.roles())
    out: dict[str, Any] = {"bitrate": bitrate, "rate_hz": rate_hz, "frames": frames}
    for name, stuffing in (("worst_case", True), ("no_stuffing", False)):
        period_bits = sum(frame_bits(n, stuffing) for n in frames.values())
        # the devices' heartbeats at the producer time + ours at own_heartbeat_s, 1 byte
        hb_bits = frame_bits(1, stuffing) * (n_nodes * hb_hz + 1.0 / opts.own_heartbeat_s)
        bps = period_bits * rate_hz + hb_bits
        out[name] = {"bits_per_period": period_bits, "bits_per_second": round(bps),
                     "load": round(bps / bitrate, 4),
                     "busy_us_per_period": round(period_bits / bitrate * 1e6, 1)}
    return out


def personality_layout(opts: dict[str, Any], personality: str) -> None:
    """The bus layout a personality needs, in ``[rig.options]`` of both ends: its
    emulator setting, and the shipped EDS its devices are built from."""
    from ehss_sim.canopen_personality import personality as parse

    p = parse(personality)
    opts.setdefault("emulator", {})["personality"] = personality
    nodes = opts.setdefault("nodes", {})
    ids = {"position": 3, "pressure": 4, "pressure2": 5}
    for role, eds in p.eds.items():
        nodes.setdefault(role, {"node_id": ids[role]})["eds"] = eds


def _run_facts(i: int, run: dict[str, Any]) -> dict[str, Any]:
    """What a run with a latched fault says about its cause: the fault, and how late the
    loop and the devices' answers were (a scheduler stall shows as both)."""
    h = run["health"]
    rig = h["rig"]
    lp = h.get("loop", {})
    return {
        "run": i,  # 0: the tracking run, then the restarts
        "counts": h.get("fault_counts", {}),
        "last_fault": h.get("last_fault"),
        "loop_lateness_max_us": lp.get("lateness_us", {}).get("max"),
        "overruns": h.get("overruns"),
        "stale_periods": rig.get("stale_periods"),
        "frames_missing": rig.get("frames_missing"),
        "late": rig.get("late"),
        "tpdo_arrival_max_us": (rig.get("tpdo_arrival_us") or {}).get("max"),
        "valve_stop_state": rig.get("stop", {}).get("valve_state"),
    }


def canopen_lifecycle(final: dict[str, Any], restarts: list[dict[str, Any]],
                      emu: dict[str, Any]) -> dict[str, Any]:
    """What the valve went through across the run and the restarts (the emulator's own
    log), and the sample-time figures of the tracking run."""
    runs = [final, *restarts]
    clean = [r for r in runs if r["health"]["faults"] == 0
             and r["health"]["rig"].get("stop", {}).get("valve_state") == "DISABLED"]
    rig = final["health"]["rig"]
    # lost = missing at its deadline and never turned up later (per run: each is its own
    # process)
    lost = [max(0, r["health"]["rig"]["frames_missing"] - r["health"]["rig"]["late"])
            for r in runs]
    return {
        "personality": emu.get("personality"),
        "tpdo_arrival_us": rig.get("tpdo_arrival_us"),
        "ambiguous_periods": rig.get("ambiguous_periods"),
        "timer_frames": rig.get("timer_frames"),
        "velocity_trips": final["health"].get("fault_counts", {}).get("velocity", 0),
        "lifecycle": {
            "runs": len(runs),
            "clean_stop_and_start": len(clean),  # 0 faults, stopped DISABLED, no reset
            "frames_lost_all_runs": sum(lost),
            "velocity_trips_all_runs": sum(r["health"].get("fault_counts", {})
                                           .get("velocity", 0) for r in runs),
            "unclean": [_run_facts(i, r) for i, r in enumerate(runs)
                        if r["health"]["faults"] or r not in clean],
            "valve_faults": emu.get("valve_faults"),
            "valve_emcy": emu.get("emcy_log"),
            "heartbeat_lost": emu.get("heartbeat_lost"),
            "emulator_sync_lag_max_ms": emu.get("sync_lag_max_ms"),
            "valve_final_state": emu.get("valve_state"),
            "valve_states_seen": sorted(set(emu.get("state_log", []))),
        },
    }
