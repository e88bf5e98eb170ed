"""The feasibility computation (ehss_sim.feasibility) against the simulated plant with
the valve held fully open: the speed the piston settles at is the capacity the module
computes, and a demand just inside it is feasible, just outside it is not."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ehss_sim.feasibility import demand, max_speed, stretches
from ehss_sim.plant import Plant

from ehss_rt.scenario import DisturbanceConfig, PlantConfig
from ehss_rt.signals import RefSample

DT = 1e-3


def _held_open_speed(p: PlantConfig, d: DisturbanceConfig, seconds: float = 1.0) -> float:
    plant = Plant(p, d)
    plant.reset(0.0)
    for _ in range(round(seconds / DT)):
        plant.step(p.u_max, DT)
    return plant.v


@pytest.mark.parametrize("F0", [0.0, 2000.0, 4000.0])
@pytest.mark.parametrize("Ps", [15e6, 21e6])
def test_max_speed_is_what_the_open_valve_gives(F0: float, Ps: float) -> None:
    """No spring (a steady speed exists), a constant load F0 against the motion."""
    p = PlantConfig(K=0.0, Ps=Ps, y_min=-10.0, y_max=10.0)
    v_sim = _held_open_speed(p, DisturbanceConfig(F0=F0))
    assert max_speed(p, F0) == pytest.approx(v_sim, rel=1e-4)


class _Ramp:
    """A constant-speed demand v [m/s]: x1d = v t."""

    def __init__(self, v: float) -> None:
        self.v = v

    def sample(self, t: float, out: RefSample) -> None:
        out.xd, out.xd1, out.xd2, out.xd3 = self.v * t, self.v, 0.0, 0.0


@pytest.mark.parametrize("F0", [0.0, 3000.0])
def test_a_demand_inside_the_open_valve_speed_is_feasible(F0: float) -> None:
    p = PlantConfig(K=0.0, y_min=-10.0, y_max=10.0)
    d = DisturbanceConfig(F0=F0)
    v_open = _held_open_speed(p, d)
    t = np.arange(0.0, 0.5, DT)
    inside = demand(p, d, _Ramp(0.98 * v_open), t)
    outside = demand(p, d, _Ramp(1.02 * v_open), t)
    assert inside.use.max() == pytest.approx(0.98, abs=0.01)
    assert outside.use.min() == pytest.approx(1.02, abs=0.01)
    assert stretches(t, inside.use) == []
    assert stretches(t, outside.use) == [(t[0], t[-1])]


def test_force_beyond_supply_is_infeasible() -> None:
    """A load above Ps A cannot be held even at rest."""
    p = PlantConfig()
    t = np.arange(0.0, 0.1, DT)
    d = DisturbanceConfig(F0=1.01 * p.Ps * p.A)
    assert demand(p, d, {"name": "multisine", "amplitudes": [0.0], "omegas": [1.0],
                         "phases": [0.0]}, t).use.min() > 1.0  # fmt: skip


def test_stretches() -> None:
    t = np.arange(8.0)
    use = np.array([0.5, 1.2, 1.3, 0.9, 0.9, 2.0, 0.1, 3.0])
    assert stretches(t, use) == [(1.0, 2.0), (5.0, 5.0), (7.0, 7.0)]


def test_study_run_reports_feasibility_and_recovery() -> None:
    """A run of the robustness study on a valve too weak for part of each sine period:
    infeasible, with a recovery error measured after the stretches; the nominal plant
    follows the same sine: feasible, nothing to recover from."""
    from ehss_sim.robustness import Task, run_task

    ref = "exp-sine"  # 5 mm at 1 Hz: 31 mm/s
    weak = run_task(Task(0, {"plant": {"Ksv": 2.5e-7}}, "uncertain", ref, "proposed"))
    assert not weak["feasible"] and weak["capacity_use_max"] > 1.0
    assert 0.0 < weak["infeasible_frac"] < 1.0
    assert weak["recovery_mm"] is not None and math.isfinite(weak["recovery_mm"])
    ok = run_task(Task(0, {}, "uncertain", ref, "proposed"))
    assert ok["feasible"] and ok["capacity_use_max"] < 1.0 and ok["recovery_mm"] is None
