"""The service and the offline runner are the same maths: a lock-step Service on the
SimRig, driven as the host app drives it (select_controller, load_trajectory, activate,
start), and `run_case` on the same case with the same start-up give the same measured
position, reference and valve command, sample by sample, to rounding."""

from __future__ import annotations

import math

import pytest
from ehss_sim.sim_rig import SimRig
from ehss_sim.study import RunCase, run_case
from service_doubles import wait_until

from ehss_rt.config import config_from_dict
from ehss_rt.scenario import deep_merge, scenario_sections
from ehss_rt.service import Service
from ehss_rt.telemetry import ACTIVE

DURATION = 2.0  # [s] of trajectory compared
REFERENCE = "sim-multisine"


def _service_run(controller: str, overlay: dict) -> tuple[dict[str, list], int, int]:
    """(telemetry of the trajectory periods, inactive periods, hold periods)."""
    data = deep_merge(
        deep_merge(scenario_sections("nominal"), overlay),
        {"loop": {"mode": "lockstep"}, "controller": {"name": controller}},
    )
    cfg = config_from_dict(data)
    svc = Service(cfg, SimRig.from_config(cfg))
    svc.start()
    try:
        svc.call("select_controller", {"name": controller})
        svc.call("load_trajectory", {"spec": {"name": REFERENCE}, "duration": DURATION + 0.5})
        svc.call("activate")
        started = svc.call("start")
        # `start` is applied at the end of the period stamped t0; the trajectory runs
        # from the next period on
        k_start = round(started["t0"] / svc.period)
        n = round(DURATION / svc.period)
        assert wait_until(lambda: svc.telemetry.head > k_start + n + 1, timeout=30.0)
        pre, _ = svc.telemetry.read(0, k_start + 1)
        cols, _ = svc.telemetry.read(k_start + 1, n)
    finally:
        svc.stop()
    assert pre["seq"] == list(range(k_start + 1)) and len(cols["seq"]) == n
    k_active = pre["state"].index(ACTIVE)  # first period after `activate` was applied
    assert all(s == ACTIVE for s in pre["state"][k_active:])
    cols["t"] = [t - started["t0"] for t in cols["t"]]  # run time: dt, 2 dt, ...
    return cols, k_active, k_start + 1 - k_active


# tight supervisor limits: the |u| and slew limit binds, in both (Supervisor.limit)
TIGHT = {"supervisor": {"u_max": 2.0, "slew_v_per_s": 300.0}}


@pytest.mark.parametrize(
    ("controller", "overlay"), [("pid", {}), ("proposed", {}), ("proposed", TIGHT)]
)
def test_service_and_offline_runner_agree_sample_by_sample(controller: str, overlay) -> None:
    svc, inactive, hold = _service_run(controller, overlay)
    assert inactive >= 1 and hold >= 1
    off = run_case(
        RunCase("nominal", REFERENCE, controller, DURATION, overlay=overlay,
                record_extra=True, inactive_periods=inactive, hold_periods=hold)
    )
    n = len(svc["t"])
    assert off.steps == n
    dt_err = max(abs(a - b) for a, b in zip(svc["t"], off.t, strict=True))
    ref_err = max(abs(a - b) for a, b in zip(svc["ref"], off.xd, strict=True))
    x_err = max(abs(a - b) for a, b in zip(svc["x"], off.x_meas, strict=True))
    u_err = max(abs(a - b) for a, b in zip(svc["u"], off.u, strict=True))
    assert dt_err < 1e-9  # same run time base
    assert ref_err < 1e-12  # [m]
    assert x_err < 1e-12  # [m]: the measured (quantised) position, the same samples
    assert u_err < 1e-9  # [V]
    # the traces are not trivially equal: the axis moves and the valve works
    assert max(svc["ref"]) - min(svc["ref"]) > 5e-3
    assert max(abs(u) for u in svc["u"]) > 0.1
    assert all(math.isfinite(u) for u in off.u)
    if overlay:  # the limits really bound
        assert max(abs(u) for u in svc["u"]) == pytest.approx(2.0)
        assert max(abs(b - a) for a, b in zip(svc["u"], svc["u"][1:], strict=False)) == (
            pytest.approx(0.3)
        )


def test_start_up_is_what_sets_the_indices() -> None:
    """The number of periods before activate/start changes nothing here (no noise on
    the nominal sensor, and the axis is at rest): the runner's default start-up gives
    the same indices as the counts a real service run had."""
    a = run_case(RunCase("nominal", REFERENCE, "proposed", 3.0, t_start=1.0))
    b = run_case(
        RunCase("nominal", REFERENCE, "proposed", 3.0, t_start=1.0,
                inactive_periods=47, hold_periods=5)
    )
    assert a.indices["Me_mm"] == pytest.approx(b.indices["Me_mm"], rel=1e-6)
    assert a.indices["mu_mm"] == pytest.approx(b.indices["mu_mm"], rel=1e-6)
