"""`ehss-rt commissioned-vs-robust`: on plants drawn from the robustness box, the
commissioning chain per plant against the family-robust gains on the same true plant.

Per plant (sample i of `robustness.draw_samples(box, n, seed)`; the default seed 3 is
none of the tuning's (1), the selection's (2) or the study's (0)):

1. **identify**: the `sysid` experiment of `ehss-rt identify` (ehss_rt.ident, through
   the service's loop, lock-step) on the true plant with its own sensors and noise,
   unloaded (a rig is commissioned without its external load: [disturbance] empty),
   then the fit; the identified model is `ident.output.plant_section` /
   `nominal_section`, as `identify --out` writes them;
2. **tune**: `tuning.tune_controller("proposed-robust", plants=(model,))`: the same law,
   options, search box, robust objective (ring term included) and budget as the
   family's `proposed-robust`, on one plant: the identified model, with the identified
   [nominal] in the law, the rig's sensors and the "uncertain" scenario's load (the
   documented load case of `tune`; the rig's real load is not known at commissioning);
3. **verify**: on the true plant (with its drawn load), every reference, as
   `ehss-rt robustness` runs them (`robustness.run_task`): `commissioned` (identified
   [nominal] + the gains of step 2) against `family` (proposed-robust as shipped: the
   paper's [nominal]) and `family-identified` (proposed-robust's gains on the identified
   [nominal]: what identification alone gives).

Per plant, also J (the tuning objective) of the commissioned and the family gains on the
identified model and on the true plant: where commissioned loses on the true plant
while it wins on the model, the model (identification, load) is the cause; where it
loses on the model too, the search did not find better than the family set. The
identification's relative errors of the fitted groups are reported with them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehss_rt.controllers import load_tuned_gains
from ehss_rt.ident.output import nominal_section, plant_section
from ehss_rt.model import HydraulicParams
from ehss_rt.scenario import deep_merge, scenario_sections
from ehss_sim.commission import identify_case
from ehss_sim.robustness import REFERENCES, Box, Task, draw_samples, load_box, map_tasks, run_task
from ehss_sim.tuning import Candidate, evaluate_robust, tune_controller

LAW = "proposed-robust"  # the family set, and the law the commissioned gains are for
SEED = 3  # plants: not the tuning's (1), the selection's (2) nor the study's (0)
IDENT_S = 30.0  # [s] identification experiment (the commissioning docs' duration)
BUDGET = {"n_init": 95, "rounds": 8, "batch": 16}  # proposed-robust's tuning budget
WAYS = ("commissioned", "family", "family-identified")
GROUPS = ("Kq", "c", "m", "B", "Ctl", "Fc", "tau")  # identification errors reported


@dataclass
class PlantTask:
    """One plant's whole chain; picklable (one per worker)."""

    sample: int
    overlay: dict[str, Any]  # the true plant (robustness sample overlay)
    base_scenario: str
    references: tuple[str, ...]
    ident_s: float = IDENT_S
    budget: tuple[int, int, int] = (BUDGET["n_init"], BUDGET["rounds"], BUDGET["batch"])
    search_seed: int = 0


def _identify(t: PlantTask) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(row, the identified model's overlay or None): the experiment unloaded, the fit."""
    data = deep_merge(scenario_sections(t.base_scenario), t.overlay)
    data["disturbance"] = {}  # commissioned unloaded
    ident, res = identify_case(t.sample, t.ident_s, data)
    row: dict[str, Any] = {"ident_fault": ident["fault"]}
    if res is None:
        row["error"] = f"identification: {ident['error']}"
        return row, None
    row["ident_wall_s"] = ident["experiment_wall_s"] + ident["fit_wall_s"]
    row["ident_rel_error"] = {k: ident["params"][k]["rel_error"]
                              for k in GROUPS if k in ident["params"]}  # fmt: skip
    row["ident_fixed"] = sorted(res.fixed)
    row["ident_validation"] = res.validation
    paper = HydraulicParams()
    model = {"plant": plant_section(res, paper), "nominal": nominal_section(res, paper),
             "sensor": data["sensor"]}  # fmt: skip
    return row, model


def _J(gains: dict[str, Any], plant: dict[str, Any], base: str) -> float:
    """The tuning objective (tuning.evaluate_robust) of `gains` on one plant overlay."""
    return evaluate_robust(Candidate(LAW, gains, plants=(plant,), robust_base=base))


def commission_plant(t: PlantTask) -> dict[str, Any]:
    """identify -> tune -> verify on one plant against the family set (module doc)."""
    c0 = time.process_time()
    row, model = _identify(t)
    row["sample"] = t.sample
    if model is None:
        return row
    n_init, rounds, batch = t.budget
    res = tune_controller(LAW, plants=(model,), n_init=n_init, rounds=rounds, batch=batch,
                          seed=t.search_seed)  # fmt: skip
    tuned = res["gains"]
    family, _ = load_tuned_gains(LAW)
    family = family or {}
    row["gains"] = tuned
    row["tune_evaluations"] = res["evaluations"]
    # J on the identified model and on the true plant (its own load), both sets; the
    # true plant with the identified [nominal] for the commissioned set, as it runs
    true_comm = {**t.overlay, "nominal": model["nominal"]}
    base = t.base_scenario
    row["J_mm"] = {
        "model": {"commissioned": res["objective_mm"], "family": _J(family, model, base)},
        "true": {"commissioned": _J(tuned, true_comm, base),
                 "family": _J(family, t.overlay, base)},
    }  # fmt: skip
    ways = {
        "commissioned": (deep_merge(true_comm, {"controller": {"proposed": tuned}}), "proposed"),
        "family": (t.overlay, LAW),
        "family-identified": (true_comm, LAW),
    }
    row["runs"] = {}
    for ref in t.references:
        row["runs"][ref] = {}
        for way, (over, law) in ways.items():
            r = run_task(Task(t.sample, over, t.base_scenario, ref, law))
            row["runs"][ref][way] = {k: r[k] for k in ("Me_mm", "diverged", "rings", "feasible",
                                                       "capacity_use_max", "recovery_mm")}
    row["cpu_s"] = time.process_time() - c0
    row["verdict"] = verdict(row)
    return row


def verdict(row: dict[str, Any]) -> dict[str, Any]:
    """Per reference who wins on M_e, and why where commissioned loses (module doc)."""
    out: dict[str, Any] = {}
    jm, jt = row["J_mm"]["model"], row["J_mm"]["true"]
    for ref, ways in row["runs"].items():
        c, f = ways["commissioned"]["Me_mm"], ways["family"]["Me_mm"]
        win = "commissioned" if c < f else "family"
        why = ""
        if win == "family":
            if not ways["family"]["feasible"]:
                why = "infeasible run: the valve limits both"
            elif jm["commissioned"] >= jm["family"]:
                why = "the search on the model did not beat the family set there"
            elif jt["commissioned"] >= jt["family"]:
                why = "better on the identified model, not on the true plant: model mismatch"
            else:  # J = p90 M_e over short runs + command smoothness + ringing
                why = "lower J on the true plant, higher M_e: J weighs smoothness and ringing too"
        out[ref] = {"winner": win, "ratio": c / f if f > 0 else math.nan, "why": why}
    return out


@dataclass
class _Reporting:
    """commission_plant, then on_row(row); picklable when on_row is."""

    on_row: Callable[[dict[str, Any]], None]

    def __call__(self, t: PlantTask) -> dict[str, Any]:
        row = commission_plant(t)
        self.on_row(row)
        return row


def run_commission_study(
    plants: int = 20,
    seed: int = SEED,
    box: Box | None = None,
    references: Sequence[str] = REFERENCES,
    executor: Executor | None = None,
    progress: bool = False,
    ident_s: float = IDENT_S,
    budget: tuple[int, int, int] | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The study's JSON-able record: per plant rows and a summary per reference.
    `on_row(row)` is called with each plant's row when it is done (in the worker)."""
    box = box or load_box()
    b = budget or (BUDGET["n_init"], BUDGET["rounds"], BUDGET["batch"])
    tasks = [PlantTask(s.index, s.overlay, s.base_scenario, tuple(references), ident_s, b)
             for s in draw_samples(box, plants, seed)]  # fmt: skip
    t0 = time.perf_counter()
    if on_row is None:
        rows = map_tasks(commission_plant, tasks, executor, progress, desc="commission")
    else:  # each plant's row as soon as it is done (a long study's partial result)
        rows = map_tasks(_Reporting(on_row), tasks, executor, progress, desc="commission")
    return {
        "box": box.source, "seed": seed, "plants": plants, "references": list(references),
        "law": LAW, "ident_s": ident_s,
        "budget": {"n_init": b[0], "rounds": b[1], "batch": b[2]},
        "rows": rows, "summary": summarise(rows, references),
        "wall_s": time.perf_counter() - t0,
    }  # fmt: skip


def summarise(rows: list[dict[str, Any]], references: Sequence[str]) -> list[dict[str, Any]]:
    """Per reference: median M_e of each way, wins of commissioned, over the plants the
    chain completed on (a failed identification is counted apart)."""
    ok = [r for r in rows if "runs" in r]
    out = []
    for ref in references:
        me = {w: np.array([r["runs"][ref][w]["Me_mm"] for r in ok], dtype=float) for w in WAYS}
        wins = sum(r["verdict"][ref]["winner"] == "commissioned" for r in ok)
        out.append({
            "reference": ref, "plants": len(ok), "failed": len(rows) - len(ok),
            "median_Me_mm": {w: float(np.median(x)) if len(x) else math.nan
                             for w, x in me.items()},
            "commissioned_wins": wins,
            "diverged": {w: sum(r["runs"][ref][w]["diverged"] for r in ok) for w in WAYS},
            "rings": {w: sum(r["runs"][ref][w]["rings"] for r in ok) for w in WAYS},
        })  # fmt: skip
    return out
