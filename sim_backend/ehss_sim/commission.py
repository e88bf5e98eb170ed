"""Commissioning on simulated rigs: draw a true plant unlike the nominal one, identify it
through the service (`ehss_rt.ident`), and compare the proposed controller on the
identified nominal with the same controller on the paper's nominal. Used by the
identification tests and by bench/identify_box.py (the README's table).

The plant box is the robustness issue's default box without the external load (a rig is
commissioned unloaded): beta_e x[0.5, 1.2], B x[0.5, 3], Ctl x[0.5, 4], m x[0.8, 1.5],
Ps 15-23 MPa, Ksv x[0.8, 1.2], Coulomb friction 0-500 N, spool lag 0-5 ms (uniform),
and noisy sensors: position noise 0-5 um (uniform) on 1 um quantisation, pressure noise
20 kPa on 5 kPa quantisation.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ehss_rt.config import config_from_dict
from ehss_rt.controllers.excitation import SysidGains
from ehss_rt.ident.experiment import run_experiment
from ehss_rt.ident.fit import FitError, fit
from ehss_rt.ident.output import nominal_section
from ehss_rt.model import HydraulicParams
from ehss_sim.study import RunCase, run_case

PAPER = HydraulicParams()
BOX: dict[str, tuple[float, float]] = {  # factor of the paper's value, or absolute
    "beta_e": (0.5, 1.2),
    "B": (0.5, 3.0),
    "Ctl": (0.5, 4.0),
    "m": (0.8, 1.5),
    "Ksv": (0.8, 1.2),
}
ABSOLUTE: dict[str, tuple[float, float]] = {"Ps": (15e6, 23e6), "Fc": (0.0, 500.0),
                                            "tau_v": (0.0, 5e-3)}  # fmt: skip
X_NOISE = (0.0, 5e-6)


def draw_plant(seed: int) -> dict[str, Any]:
    """One true plant and its sensors from the box (module docstring), reproducible."""
    rng = np.random.default_rng([seed, 12])
    plant = {k: float(getattr(PAPER, k) * rng.uniform(*b)) for k, b in BOX.items()}
    plant.update({k: float(rng.uniform(*b)) for k, b in ABSOLUTE.items()})
    # the plant's RK4 is stable on the spool lag only for a step h < 2.78 tau_v: substeps
    # so that h <= 2 tau_v (a 0.2 ms spool at 1 kHz diverges with one step per period)
    plant["substeps"] = max(1, min(100, math.ceil(1e-3 / (2.0 * plant["tau_v"]))))
    sensor = {"x_noise_std": float(rng.uniform(*X_NOISE)), "x_quant": 1e-6,
              "p_noise_std": 2e4, "p_quant": 5e3, "seed": seed}  # fmt: skip
    return {"plant": plant, "sensor": sensor}


def truth_groups(plant: dict[str, Any]) -> dict[str, float]:
    """The fitted groups (ehss_rt.ident.model_sim.PARAMS) of a true plant."""
    fields = HydraulicParams.model_fields
    p = PAPER.model_copy(update={k: v for k, v in plant.items() if k in fields})
    return {
        "Kq": p.Cd * p.w * p.Ksv / math.sqrt(p.rho),
        "c": 4.0 * p.beta_e / p.Vt,
        "Ctl": p.Ctl,
        "m": p.m,
        "B": p.B,
        "K": p.K,
        "Fc": float(plant.get("Fc", 0.0)),
        "F0": 0.0,
        "tau": float(plant.get("tau_v", 0.0)),
    }


def tracking_Me(truth: dict[str, Any], nominal: dict[str, Any], seed: int,
                duration: float = 10.0) -> float:  # fmt: skip
    """M_e [mm] of `proposed` on sim-multisine (index window from 1 s, as compare) on the
    true plant and sensors, with the given [nominal]."""
    overlay = {"plant": truth["plant"], "sensor": truth["sensor"], "nominal": nominal}
    case = RunCase("nominal", "sim-multisine", "proposed", duration, overlay,
                   "commission", seed=seed, record=False, t_start=1.0)  # fmt: skip
    return float(run_case(case).indices["Me_mm"])


def identify_case(seed: int, duration: float = 30.0,
                  truth: dict[str, Any] | None = None) -> tuple[dict[str, Any], Any]:  # fmt: skip
    """Draw (or take) a plant and identify it on the lock-step simulated rig through the
    service: the row (estimates against the truth) and the FitResult (None on an error)."""
    truth = truth or draw_plant(seed)
    cfg = config_from_dict({**truth, "loop": {"mode": "lockstep"}}, f"plant {seed}")
    t0 = time.perf_counter()
    rec = run_experiment(cfg, SysidGains(duration_s=duration))
    t1 = time.perf_counter()
    row: dict[str, Any] = {"seed": seed, "truth": truth, "samples": rec.n,
                           "fault": rec.fault, "experiment_wall_s": t1 - t0}  # fmt: skip
    if rec.fault is not None:
        row["error"] = f"fault during the experiment: {rec.fault}"
        return row, None
    try:
        res = fit(rec, cfg.nominal)
    except FitError as exc:
        row["error"] = str(exc)
        return row, None
    row["fit_wall_s"] = time.perf_counter() - t1
    tg = truth_groups(truth["plant"])
    row["params"] = {
        k: {"truth": tg[k], "value": v, "half_width": res.half_width[k],
            "rel_error": (v - tg[k]) / tg[k] if tg[k] else None,
            "within_interval": abs(v - tg[k]) <= res.half_width[k]}
        for k, v in res.params.items()
    }
    row["fit"], row["validation"] = res.fit, res.validation
    return row, res


def commission_case(seed: int, duration: float = 30.0, track_s: float = 10.0,
                    truth: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """`identify_case`, then tracking compared on the identified vs the paper's nominal."""
    truth = truth or draw_plant(seed)
    row, res = identify_case(seed, duration, truth)
    if res is None:
        return row
    nom = nominal_section(res, PAPER)  # the config's [nominal] is the paper's
    row["Me_identified_mm"] = tracking_Me(truth, nom, seed, track_s)
    row["Me_paper_mm"] = tracking_Me(truth, PAPER.model_dump(), seed, track_s)
    row["Me_ratio"] = row["Me_identified_mm"] / row["Me_paper_mm"]
    return row
