"""Controller divergence (supervisor `weight_max`, fault controller_diverged): the RBF
laws' normalised weights stay O(1) on the paper's references and blow up with an absurd
adaptation rate; the check trips in the very period they pass weight_max, before the
command goes non-finite, and never for a law without adaptive states."""

from __future__ import annotations

import math

from ehss_sim.study import build_config

from ehss_rt.bench.weights import ABSURD, DT, closed_loop
from ehss_rt.controllers import kernels
from ehss_rt.period import Period
from ehss_rt.signals import RefSample, State
from ehss_rt.supervisor import Supervisor


def test_no_trip_on_the_papers_hardest_reference() -> None:
    # the largest weights of the paper's references x both scenarios: uncertain
    # sim-multisine (measured peak 0.95 for nn, 0.79 for proposed; weight_max 10)
    for law in ("proposed", "nn"):
        peaks, verdicts, nonfinite = closed_loop(law, "uncertain", "sim-multisine", 10.0)
        assert not nonfinite and not any(verdicts)
        assert 0.05 < max(peaks) < 2.0, (law, max(peaks))


def test_absurd_adaptation_rate_trips_when_the_weights_pass_weight_max() -> None:
    peaks, verdicts, _ = closed_loop("proposed", "nominal", "exp-sine", 2.0, ABSURD)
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
    # the law's own update makes its last weight NaN (0 x inf): the peak it keeps is inf
    law._c[kernels.C_L3] = math.inf  # type: ignore[attr-defined]
    law.step(State(), RefSample())
    assert law._W[-1] != law._W[-1]  # type: ignore[attr-defined]
    assert law.adaptive_peak() == math.inf and "inf" in sup.diverged(law)
    pid = Period(cfg, DT, sup, "pid").slot.ctrl
    assert pid.adaptive_peak() == 0.0 and sup.diverged(pid) == ""
    off = Supervisor(cfg.supervisor.model_copy(update={"weight_max": 0.0}), DT)
    assert off.diverged(law) == ""  # 0 = off
