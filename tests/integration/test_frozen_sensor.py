"""A position sensor frozen while its counter advances: a lock-step Service on
the simulated rig tracking the paper's multi-sine, the freeze injected through the rig
while the axis moves; `frozen_sensor` latches within 50 periods with the valve null, and
the same run without the freeze trips nothing."""

from __future__ import annotations

import pytest
from ehss_sim.sim_rig import SimRig

from ehss_rt.bench.plausibility import lockstep_run
from ehss_rt.config import config_from_dict
from ehss_rt.service import Service
from ehss_rt.telemetry import FAULT, FAULT_INDEX


def _tracking_at_full_speed(supervisor: dict) -> tuple[Service, SimRig]:
    """A lock-step service on the sim rig, pid on exp-sine, 1.2 s in: the sine at full
    speed, the valve open."""
    cfg = config_from_dict({"loop": {"mode": "lockstep"}, "controller": {"name": "pid"},
                            "supervisor": supervisor})
    rig = SimRig.from_config(cfg)
    svc = Service(cfg, rig)
    svc.start()
    svc.call("load_trajectory", {"spec": {"name": "exp-sine"}, "duration": 5.0})
    svc.call("activate")
    svc.call("start")
    svc.wait_periods(1200, timeout=60.0)
    return svc, rig


@pytest.mark.parametrize("scenario", ["nominal", "uncertain"])
def test_freeze_latches_within_50_periods_and_healthy_runs_do_not(scenario: str) -> None:
    frozen = lockstep_run(scenario, "proposed", "sim-multisine", 2.5, freeze_at=1.5)
    assert frozen["fault"] == "frozen_sensor"
    assert 0 < frozen["periods_to_trip"] <= 50
    healthy = lockstep_run(scenario, "proposed", "sim-multisine", 2.5)
    assert healthy["fault"] is None and healthy["closest_mm"] < 0.15


def test_frozen_sensor_nulls_the_valve_even_with_reaction_hold() -> None:
    supervisor = {"fault_reaction": "hold"}
    svc, rig = _tracking_at_full_speed(supervisor)
    try:  # the sine at full speed
        rig.inject("freeze")
        svc.wait_periods(200, timeout=60.0)
        cols, _ = svc.telemetry.read(svc.telemetry.head - 50, 50)
    finally:
        svc.stop()
    assert svc.sup.fault_code == FAULT_INDEX["frozen_sensor"]
    assert not svc.sup.holding  # the measurement is untrusted: no hold on it
    assert all(s == FAULT for s in cols["state"]) and all(u == 0.0 for u in cols["u"])


def test_tolerated_stale_samples_with_the_valve_open_are_not_a_frozen_sensor() -> None:
    """A late bus repeats the last sample (not fresh, same seq) for a while: within
    max_stale_periods that is tolerated, and an old position says nothing about motion, so
    it must not read as a frozen sensor (it did, before: identify over the CAN emulator at
    200 Hz with a 0.5 s stale tolerance latched frozen_sensor)."""
    supervisor = {"max_stale_periods": 100}
    svc, rig = _tracking_at_full_speed(supervisor)
    try:  # the sine at full speed: the valve is open
        rig.inject("missing", samples=80)  # 80 stale periods: fewer than max_stale_periods
        svc.wait_periods(300, timeout=60.0)
        st = svc.status()
    finally:
        svc.stop()
    assert st["state"] == "active", st["fault"]
    assert svc.sup.faults == 0
