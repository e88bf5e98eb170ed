"""On real SocketCAN (vcan0): the service + CAN driver in this process, the rig emulator
in another, at the reduced rate of deploy/vcan.toml. The closed loop converges, and
candump (can-utils) captures frames that cantools decodes against the DBC with the
values the service saw and commanded."""

from __future__ import annotations

import collections
import itertools

import pytest
from helpers_can import (
    Candump,
    decode_log,
    emulator,
    on_time_errors,
    service,
    settle,
    vcan_config,
    wait_for,
)

pytestmark = pytest.mark.vcan

TRACK_S = 12.0  # a bit more than one period of the 0.1 Hz sine


def test_closed_loop_tracks_and_candump_decodes_the_frames(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    cfg = vcan_config()
    rate = cfg.loop.rate_hz
    dump = Candump(vcan_channel)
    try:
        with emulator(), service(cfg) as svc:
            # the heavy calls first (trajectory build and checks on this thread), then a
            # clean loop, then arm
            svc.call("load_trajectory", {"spec": cfg.reference.model_dump(exclude_none=True)},
                     timeout=60)
            settle(svc)
            svc.call("activate", timeout=30)
            svc.call("start", timeout=30)
            k0 = svc.status()["seq"]
            n = int(TRACK_S * rate)
            wait_for(lambda: svc.status()["seq"] - k0 >= n, TRACK_S * 10, f"{n} periods")
            st = svc.status()
            assert st["state"] == "active", st["fault"]
            cols, _ = svc.telemetry.read(svc.telemetry.head - int(6 * rate), int(6 * rate))
            xs, es, us = cols["x"], cols["e"], cols["u"]
            run, _ = svc.telemetry.read(svc.telemetry.head - n, n)  # the tracking
            es = on_time_errors(run["t"], run["e"], 1.0 / rate)
            rig = svc.health()["rig"]
    finally:
        dump.stop()
    # --- the loop converged: it followed the 5 mm sine with a small error
    # tracked the 5 mm sine with a small error, on the periods the loop kept
    assert len(es) >= 2 * rate, f"the loop kept time for only {len(es)} periods of {n}"
    assert max(abs(e) for e in es) < 1.5e-3, max(abs(e) for e in es)
    assert max(xs) - min(xs) > 4e-3
    assert rig["fresh_periods"] > 0.8 * rig["periods"], rig
    # --- the frames on the wire, read by tools we did not write
    logged, unknown = decode_log(dump.frames())
    assert not unknown, [hex(i) for i in unknown]
    by_name = collections.defaultdict(list)
    for f in logged:
        by_name[f.name].append(f)
    syncs = [int(f.values["SyncCounter"]) for f in by_name["SYNC"]]
    assert len(syncs) >= TRACK_S * rate
    steps = collections.Counter((b - a) % 256 for a, b in itertools.pairwise(syncs))
    assert steps[1] >= 0.99 * (len(syncs) - 1), steps  # +1 per period, rolling at 256
    # every SYNC answered by position + pressure carrying its counter
    pos_counters = {int(f.values["PositionCounter"]) for f in by_name["SensorPosition"]}
    prs_counters = {int(f.values["PressureCounter"]) for f in by_name["SensorPressure"]}
    assert pos_counters and pos_counters <= set(syncs) and prs_counters <= set(syncs)
    # positions the service measured are exactly values on the wire (1 um resolution)
    wire_x = {round(f.values["Position"] * 1e3) for f in by_name["SensorPosition"]}  # um
    assert {round(x * 1e6) for x in xs} <= wire_x
    # the setpoints commanded (u [V] -> % of 10 V) are on the wire, enabled
    enabled = [f for f in by_name["ValveSetpoint"] if f.values["Enable"] == 1]
    assert len(enabled) >= TRACK_S * rate * 0.9
    wire_pct = {round(f.values["SpoolCommand"] * 100) + d for f in enabled for d in (-1, 0, 1)}
    cmd_pct = {round(u * 10 * 100) for u in us}  # 0.01 % units, +-1 for the rounding
    assert cmd_pct <= wire_pct
    for f in enabled:
        assert -100.0 <= f.values["SpoolCommand"] <= 100.0
    # pressures in range, heartbeats of all three nodes operational
    for f in by_name["SensorPressure"]:
        assert 0.0 <= f.values["P1"] <= 60.0 and 0.0 <= f.values["P2"] <= 60.0
        assert f.values["PressureStatus"] == 0
    for node in ("Controller", "Valve", "Sensor"):
        states = [int(f.values["NmtState"]) for f in by_name[f"Heartbeat_{node}"]]
        assert states.count(5) >= 5, (node, states)
