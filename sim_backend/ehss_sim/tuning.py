"""`ehss-rt tune`: a documented search for PID (47) and DSC (48) gains on the SIL model,
so that the comparison's "-tuned" rows are a good baseline, not the paper's numbers.

Objective J(gains) = mean over the tuning cases of (M_e + mu + sigma) [mm] (the three
indices the paper ranks by) + LAMBDA_DU x mean |u_k - u_(k-1)| [V per 1 ms period].
The second term is there because, without it, the search finds DSC gains that track
well in simulation by chattering the valve between the limits every millisecond on
sensor noise (4 V per period): no real servo valve would be run like that, and the
paper itself values a smooth control signal (Fig. 10). LAMBDA_DU = 0.2 mm per V/period
changes nothing for a smooth command (0.02-0.1 V/period) and makes chatter cost as much
as a few tenths of a millimetre of tracking error. A diverged run or gains outside the
controller's bounds cost 1e6. Tuning cases: both scenarios (nominal, uncertain) x the simulation
references (sim-multisine 6 s, sim-square 5 s) and exp-sine 3 s; same plant, sensors and
loop period as `compare` (the config's [loop] rate_hz: a 200 Hz rig is tuned at 5 ms).

Search, in log10 space of each gain, bounded by a box:
  1. the start point (the paper's or default gains) and `n_init` log-uniform random
     points in the box, all evaluated as one parallel batch;
  2. `rounds` refinement rounds: `batch` points drawn around the best so far with a
     Gaussian step of `sigma0` decades halved every round, clipped to the box, each
     round evaluated as one parallel batch.
Seeded (`seed`): the same command gives the same gains. Candidates go through any
concurrent.futures-style executor (default: local processes; see ehss_sim.executor).

Robust tuning (`ehss-rt tune --robust N`): instead of the two scenarios, each
candidate runs on N true plants drawn from the robustness box (ehss_sim.robustness,
draws seeded by `robust_seed`, default 1: not the plants `robustness --seed 0` judges
them on) x the same three references, and
J_robust = the ROBUST_Q = 90th percentile of M_e over those runs [mm] + LAMBDA_DU x mean
|du| [V per period]; a diverged or non-finite run counts as DIVERGED_MM = 100 mm, so a
candidate that loses more than 10 % of the plants is never chosen. Every run uses the
compiled runner (ehss_sim.batch, equal to run_case to rounding).

`proposed-robust` (`tune --controllers proposed-robust --robust N`): the proposed law's
whole gain set with the robust-adaptive options (SEARCH_BOX below), the ringing fraction
added to J_robust (RING_MM); stored under "proposed-robust" (docs/robust-control.md).
`pid-robust`, `dsc-robust`, `nn-robust`: the baselines searched with exactly that
objective (ring term included) on the same plants and budget, so that the family
comparison gives every law the same tuning effort; nn-robust with the same options on
and the same searched set as proposed-robust.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Iterable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import ValidationError

from ehss_rt.config import ConfigError
from ehss_rt.controllers import REGISTRY
from ehss_rt.scenario import SCENARIO_NAMES, deep_merge
from ehss_sim.batch import run_case_compiled
from ehss_sim.robustness import map_tasks
from ehss_sim.study import RunCase, build_config

PENALTY = 1e6
LAMBDA_DU = 0.2  # [mm per (V per period)], see the module docstring
ROBUST_Q = 90.0  # percentile of M_e in the robust objective
DIVERGED_MM = 100.0  # M_e a diverged run counts as in the robust objective

# controller -> {gain: (low, high)} searched in log10; other gains keep their defaults
SEARCH_BOX: dict[str, dict[str, tuple[float, float]]] = {
    "pid": {"kp": (100.0, 1e5), "ki": (10.0, 1e6), "kd": (1e-4, 100.0)},
    "dsc": {
        "k1": (5.0, 1000.0),
        "k2": (5.0, 1000.0),
        "k3": (5.0, 1000.0),
        "alpha2": (6e-4, 0.02),
        "alpha3": (6e-4, 0.02),
    },
}

# `proposed-robust` (docs/robust-control.md): the proposed law (11)-(40), run as
# "proposed" with its whole [controller.proposed] set, the robust-adaptive options on,
# started from the tuned DSC's backbone (tuned_gains.json "dsc", as proposed-tuned);
# searched: the backbone, the adaptation rates, the e-modification gains and the
# projection radius (the dead zone on e1 is left off: alone it made the family ring
# more, docs/robust-control.md).
# Its robust objective adds RING_MM x the fraction of ringing runs (the study's detector,
# ehss_sim.robustness.ringing), so the search cannot buy M_e with sustained oscillation.
SEARCH_BOX["proposed-robust"] = {
    **SEARCH_BOX["dsc"],  # the backbone too: the tuned DSC's rings on part of the family
    "gamma1": (0.5, 50.0),
    "gamma2": (0.5, 50.0),
    "gamma3": (0.5, 50.0),
    "delta1": (0.1, 100.0),
    "delta2": (0.1, 100.0),
    "delta3": (0.1, 100.0),
    "w_max": (0.02, 2.0),
}
# the baselines, searched like proposed-robust (module docstring): each from its -tuned
# set, nn-robust over proposed-robust's box with the same options on
SEARCH_BOX["pid-robust"] = dict(SEARCH_BOX["pid"])
SEARCH_BOX["dsc-robust"] = dict(SEARCH_BOX["dsc"])
SEARCH_BOX["nn-robust"] = dict(SEARCH_BOX["proposed-robust"])
ROBUST_FIXED: dict[str, Any] = {"leakage": "e", "freeze_on_saturation": True}
# tuned name -> the law (and section) it runs; these get the ring term (RING_MM)
TUNE_AS = {"proposed-robust": "proposed", "pid-robust": "pid", "dsc-robust": "dsc",
           "nn-robust": "nn"}  # fmt: skip
# tuned name -> (tuned_gains.json key its search starts from, fields taken, options fixed)
START_FROM: dict[str, tuple[str, tuple[str, ...] | None, dict[str, Any]]] = {
    "proposed-robust": ("dsc", ("k1", "k2", "k3", "alpha2", "alpha3"), ROBUST_FIXED),
    "nn-robust": ("dsc", ("k1", "k2", "k3", "alpha2", "alpha3"), ROBUST_FIXED),
    "pid-robust": ("pid", None, {}),
    "dsc-robust": ("dsc", None, {}),
}
RING_MM = 20.0  # [mm] x the ringing fraction, added to J_robust (the TUNE_AS sets)

# reference -> (duration, start of the index window) [s], windows as in compare
TUNE_REFERENCES: dict[str, tuple[float, float]] = {
    "sim-multisine": (6.0, 1.0),
    "sim-square": (5.0, 0.0),
    "exp-sine": (3.0, 1.0),
}


@dataclass
class Candidate:
    """One evaluation: picklable, so it can run in a worker process or on a cluster."""

    controller: str
    gains: dict[str, Any]
    overlay: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    references: dict[str, tuple[float, float]] = field(
        default_factory=lambda: dict(TUNE_REFERENCES)
    )
    scenarios: tuple[str, ...] = SCENARIO_NAMES
    duration_scale: float = 1.0
    # robust tuning: sampled plants' overlays laid over `robust_base` (empty: scenarios)
    plants: tuple[dict[str, Any], ...] = ()
    robust_base: str = "uncertain"


def evaluate(c: Candidate) -> float:
    """J(gains) for one candidate (see module doc). Never raises for bad gains."""
    if c.plants:
        return evaluate_robust(c)
    over = deep_merge(c.overlay, {"controller": {c.controller: c.gains}})
    total, n = 0.0, 0
    for sc in c.scenarios:
        try:
            cfg = build_config(sc, over, c.source)
        except ConfigError:
            return PENALTY  # outside the controller's own bounds
        for ref, (dur, t_start) in c.references.items():
            d = dur * c.duration_scale
            case = RunCase(sc, ref, c.controller, d, over, c.source, record=False,
                           t_start=min(t_start, 0.5 * d))  # fmt: skip
            try:
                res = run_case_compiled(case, config=cfg)
            except (ValueError, ValidationError):
                return PENALTY  # e.g. a filter constant the controller rejects
            i = res.indices
            if i["diverged"] or i["nonfinite"]:
                return PENALTY
            total += i["Me_mm"] + i["mu_mm"] + i["sigma_mm"] + LAMBDA_DU * i["du_mean_V"]
            n += 1
    return total / n if n else PENALTY


def evaluate_robust(c: Candidate) -> float:
    """J_robust(gains): a high percentile of M_e over the sampled plants (module doc)."""
    me: list[float] = []
    du: list[float] = []
    law = TUNE_AS.get(c.controller, c.controller)
    rings = c.controller in TUNE_AS  # the ringing penalty (see RING_MM)
    n_ring = 0
    for plant in c.plants:
        over = deep_merge(deep_merge(c.overlay, plant), {"controller": {law: c.gains}})
        try:
            cfg = build_config(c.robust_base, over, c.source)
        except ConfigError:
            return PENALTY
        for ref, (dur, t_start) in c.references.items():
            d = dur * c.duration_scale
            case = RunCase(c.robust_base, ref, law, d, over, c.source, record=rings,
                           t_start=min(t_start, 0.5 * d))  # fmt: skip
            try:
                res = run_case_compiled(case, config=cfg)
            except (ValueError, ValidationError):
                return PENALTY
            i = res.indices
            bad = i["diverged"] or i["nonfinite"] or not math.isfinite(i["Me_mm"])
            n_ring += rings and not bad and _rings(res, case)
            me.append(DIVERGED_MM if bad else min(i["Me_mm"], DIVERGED_MM))
            du.append(0.0 if bad else i["du_mean_V"])
    ring = RING_MM * n_ring / len(me) if me else 0.0
    return float(np.percentile(me, ROBUST_Q)) + LAMBDA_DU * float(np.mean(du)) + ring


def _rings(res: Any, case: RunCase) -> bool:
    """The study's ringing detector on the run's index window."""
    from ehss_sim.robustness import REF_BAND_HZ, RING_F_MIN, ringing

    t = np.asarray(res.t)
    e = (np.asarray(res.y) - np.asarray(res.xd))[t >= case.t_start]
    f_lo = max(RING_F_MIN, 4.0 * REF_BAND_HZ.get(case.reference_name, 1.0))
    return ringing(e, case.dt, f_lo)[0]


def _to_log(g: dict[str, float], box: dict[str, tuple[float, float]]) -> list[float]:
    return [math.log10(min(max(g[k], lo), hi)) for k, (lo, hi) in box.items()]


def _from_log(z: Iterable[float], box: dict[str, tuple[float, float]]) -> dict[str, float]:
    out = {}
    for (k, (lo, hi)), zi in zip(box.items(), z, strict=True):
        out[k] = float(f"{min(max(10.0**zi, lo), hi):.4g}")  # 4 significant digits
    return out


def _map(executor: Executor | None, cands: list[Candidate], progress: bool = False
         ) -> list[float]:  # fmt: skip
    return map_tasks(evaluate, cands, executor, progress, desc="tune")


def tune_controller(
    controller: str,
    executor: Executor | None = None,
    overlay: dict[str, Any] | None = None,
    source: str = "",
    n_init: int = 47,
    rounds: int = 6,
    batch: int = 12,
    sigma0: float = 0.3,
    seed: int = 0,
    duration_scale: float = 1.0,
    log: Any = None,
    plants: tuple[dict[str, Any], ...] = (),
    progress: bool = False,
) -> dict[str, Any]:
    """Search gains for `controller` ("pid" or "dsc"), on the scenarios or, when
    `plants` (overlays from robustness.draw_samples) are given, robustly on them.
    Returns the result record."""
    if controller not in SEARCH_BOX:
        raise ValueError(f"tune: no search box for {controller!r}; known: {list(SEARCH_BOX)}")
    box = SEARCH_BOX[controller]
    defaults = REGISTRY[controller].Gains().model_dump()
    if controller in START_FROM:  # from the -tuned set, options on (see SEARCH_BOX)
        from ehss_rt.controllers import load_tuned_gains

        key, fields, fixed = START_FROM[controller]
        tuned, _ = load_tuned_gains(key)
        tuned = tuned or {}
        take = fields if fields is not None else tuple(tuned)
        defaults = {**defaults, **{k: tuned[k] for k in take if k in tuned}, **fixed}
    rng = random.Random(seed)
    lows = [math.log10(lo) for lo, _ in box.values()]
    highs = [math.log10(hi) for _, hi in box.values()]
    t0 = time.perf_counter()

    fixed = START_FROM[controller][2] if controller in START_FROM else {}

    def cand(g: dict[str, float]) -> Candidate:  # the fixed options run in every candidate
        return Candidate(controller, {**fixed, **g}, overlay or {}, source,
                         duration_scale=duration_scale, plants=plants)  # fmt: skip

    start = {k: float(defaults[k]) for k in box}
    pts = [start] + [
        _from_log([rng.uniform(lo, hi) for lo, hi in zip(lows, highs, strict=True)], box)
        for _ in range(n_init)
    ]
    scores = _map(executor, [cand(g) for g in pts], progress)
    history = list(zip(pts, scores, strict=True))
    start_score = scores[0]
    best_g, best_J = min(history, key=lambda h: h[1])
    if log:
        log(f"{controller}: start J={start_score:.4g}, best of {len(pts)} initial J={best_J:.4g}")
    sig = sigma0
    for rnd in range(rounds):
        z_best = _to_log(best_g, box)
        pts = [_from_log([zi + rng.gauss(0.0, sig) for zi in z_best], box) for _ in range(batch)]
        scores = _map(executor, [cand(g) for g in pts], progress)
        history += list(zip(pts, scores, strict=True))
        g, J = min(zip(pts, scores, strict=True), key=lambda h: h[1])
        if best_J > J:
            best_g, best_J = g, J
        if log:
            log(f"{controller}: round {rnd + 1}/{rounds} sigma={sig:.3g} best J={best_J:.4g}")
        sig *= 0.5
    gains = {**defaults, **best_g}
    return {
        "gains": gains,
        "objective_mm": best_J,
        "start_objective_mm": start_score,
        "evaluations": len(history),
        "wall_s": time.perf_counter() - t0,
    }
