"""[rig] position_offset, position_sign, valve_polarity, chambers_swapped: applied once in
the generic Rig layer, for every backend, and by the service."""

from __future__ import annotations

from ehss_sim.sim_rig import SimRig

from ehss_rt.config import config_from_dict
from ehss_rt.rig import Command, RigConfig
from ehss_rt.service import Service

BASE = {"loop": {"mode": "lockstep"}, "rig": {"options": {"y0": 0.02}}}


def _pulse(frame: dict, n: int = 50) -> tuple[float, float, float, float]:
    """(x at rest, x after n periods of +1 V, the mean of p1 - p2 over them (its sign is
    the sign of the velocity reached: m v = integral of P_L A - B v - K x), the command the
    plant saw)."""
    cfg = config_from_dict({**BASE, "rig": {**BASE["rig"], **frame}})
    rig = SimRig.from_config(cfg)
    rig.set_frame(cfg.rig)
    with rig:
        x0 = rig.read().x
        dp = 0.0
        for k in range(n):
            rig.write(Command(u=1.0, enable=True, seq=k))
            m = rig.read()
            dp += (m.p1 - m.p2) / n
        return x0, m.x, dp, rig._u


def test_identity_frame_is_the_backend_itself() -> None:
    x0, x1, dp, seen = _pulse({})
    assert abs(x0 - 0.02) < 1e-9 and x1 > x0 and dp > 0.0 and seen == 1.0
    assert RigConfig().identity_frame


def test_offset_and_sign_map_the_reading_and_polarity_flips_the_command() -> None:
    x0, x1, dp, _ = _pulse({"position_offset": 0.05, "position_sign": -1})
    assert abs(x0 - (-(0.02 - 0.05))) < 1e-9  # x = sign (reading - offset)
    assert x1 < x0 and dp > 0.0  # the valve still fills chamber 1; the reading is reversed
    x0, x1, dp, seen = _pulse({"valve_polarity": -1})
    assert x1 < x0 and dp < 0.0 and seen == -1.0  # a positive command fills chamber 2
    x0, x1, dp, _ = _pulse({"chambers_swapped": True})
    assert x1 > x0 and dp < 0.0  # p1 and p2 exchanged


def test_the_service_applies_the_config_frame_to_the_rig_it_is_given() -> None:
    cfg = config_from_dict({**BASE, "rig": {**BASE["rig"], "position_sign": -1}})
    rig = SimRig.from_config(cfg)
    svc = Service(cfg, rig)
    svc.start()
    try:
        assert svc.wait_periods(3, timeout=5.0)
        assert abs(svc.status()["x"] + 0.02) < 1e-4  # the spring moves it 10 um meanwhile
    finally:
        svc.stop()
