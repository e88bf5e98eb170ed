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
    out: dict[str, Any] = {"bitrate": bitrate, "rate_hz": rate_hz, "frames": PERIOD_FRAMES}
    for name, stuffing in (("worst_case", True), ("no_stuffing", False)):
        period_bits = sum(frame_bits(n, stuffing) for n in PERIOD_FRAMES.values())
        # 3 device heartbeats at the producer time + ours at own_heartbeat_s, 1 byte each
        hb_bits = frame_bits(1, stuffing) * (3 * hb_hz + 1.0 / opts.own_heartbeat_s)
        bps = period_bits * rate_hz + hb_bits
        out[name] = {"bits_per_period": period_bits, "bits_per_second": round(bps),
                     "load": round(bps / bitrate, 4),
                     "busy_us_per_period": round(period_bits / bitrate * 1e6, 1)}
    return out
