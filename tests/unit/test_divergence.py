"""Controller divergence (supervisor `weight_max`, fault controller_diverged): the RBF
laws' normalised weights stay O(1) on the paper's references and blow up with an absurd
adaptation rate; the check trips in the very period they pass weight_max, before the
command goes non-finite, and never for a law without adaptive states."""

from __future__ import annotations

import math

from ehss_sim.plant import Plant
from ehss_sim.study import build_config

from ehss_rt.period import Period
from ehss_rt.reference import build_reference
from ehss_rt.reference.selector import Trajectory
from ehss_rt.rig import Measurement
from ehss_rt.signals import RefSample
from ehss_rt.supervisor import Supervisor

DT = 1e-3


def closed_loop(controller: str, scenario: str, reference: str, seconds: float,
                gains: dict[str, float] | None = None) -> tuple[list[float], list[str], bool]:
    """The service's period on the simulated plant: per period the law's adaptive peak
    and the supervisor's divergence verdict; and whether the law went non-finite."""
    cfg = build_config(scenario)
    ref = build_reference({"name": reference})
    plant = Plant(cfg.plant, cfg.disturbance, cfg.sensor, seed=0)
    r0 = RefSample()
    ref.sample(0.0, r0)
    plant.reset(r0.xd)
    sup = Supervisor(cfg.supervisor, DT)
    core = Period(cfg, DT, sup, controller)
    ctrl = core.slot.ctrl
    if gains:
        ctrl.set_gains(gains)
    m = Measurement()
    sup.transition("start")
    plant.measure(m)
    core.observe(m)
    plant.step(0.0, DT)
    core.activate(0.0)
    sup.transition("activate")
    core.start(Trajectory(ref, None, {"name": reference}, (0.0, 0.0, 0.0, 0.0)), DT)
    peaks, verdicts = [], []
    for k in range(round(seconds / DT)):
        plant.measure(m)
        core.observe(m)
        u = sup.limit(core.control((k + 2) * DT))
        peaks.append(ctrl.adaptive_peak())
        verdicts.append(sup.diverged(ctrl))
        if ctrl.nonfinite:
            break
        plant.step(u, DT)
    return peaks, verdicts, ctrl.nonfinite


def test_no_trip_on_the_papers_hardest_reference() -> None:
    # the largest weights of the paper's references x both scenarios: uncertain
    # sim-multisine (measured peak 0.95 for nn, 0.79 for proposed; weight_max 10)
    for law in ("proposed", "nn"):
        peaks, verdicts, nonfinite = closed_loop(law, "uncertain", "sim-multisine", 10.0)
        assert not nonfinite and not any(verdicts)
        assert 0.05 < max(peaks) < 2.0, (law, max(peaks))


def test_absurd_adaptation_rate_trips_when_the_weights_pass_weight_max() -> None:
    g = {"gamma1": 1e4, "gamma2": 1e4, "gamma3": 1e4}
    peaks, verdicts, _ = closed_loop("proposed", "nominal", "exp-sine", 2.0, g)
    first = next(i for i, v in enumerate(verdicts) if v)
    assert all(p <= 10.0 for p in peaks[:first]) and peaks[first] > 10.0  # that period
    assert "diverged" in verdicts[first] and "weight_max 10" in verdicts[first]
    assert first < 100  # tens of periods after the gains, long before non-finite
    assert first < len(peaks) - 1  # the trip comes before any non-finite step


def test_nonfinite_weights_trip_and_laws_without_weights_never() -> None:
    cfg = build_config("nominal")
    sup = Supervisor(cfg.supervisor, DT)
    law = Period(cfg, DT, sup, "proposed").slot.ctrl
    assert law.adaptive_peak() == 0.0 and sup.diverged(law) == ""
    law._W = (*law._W[:-1], math.nan)  # type: ignore[attr-defined]
    assert law.adaptive_peak() == math.inf and "inf" in sup.diverged(law)
    pid = Period(cfg, DT, sup, "pid").slot.ctrl
    assert pid.adaptive_peak() == 0.0 and sup.diverged(pid) == ""
    off = Supervisor(cfg.supervisor.model_copy(update={"weight_max": 0.0}), DT)
    assert off.diverged(law) == ""  # 0 = off
