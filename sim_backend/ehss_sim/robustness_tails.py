"""Where `proposed-robust` misses a target, from a study's runs.json (`ehss-rt robustness
--out DIR`): the ringing runs, the p95 tail of the sines, the recovery misses, and any
law's diverged runs split into unstable (non-finite or end stop) and M_e > 5 mm only.

    python -m ehss_sim.robustness_tails DIR [LAW]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ehss_sim.robustness import RECOVERY_FACTOR, draw_samples, load_box

NEAR = 0.8  # capacity use above which a feasible run counts as near the valve's limit


def tails(rows: list[dict[str, Any]], seed: int, law: str = "proposed-robust") -> dict[str, Any]:
    n = 1 + max(r["sample"] for r in rows)
    params = {s.index: s.params for s in draw_samples(load_box(), n, seed)}
    out: dict[str, Any] = {"law": law, "ringing": [], "tail": {}, "recovery_misses": {},
                           "diverged": {}}  # fmt: skip
    mine = [r for r in rows if r["controller"] == law]
    for r in mine:
        if r["feasible"] and r["rings"]:
            p = params[r["sample"]]
            out["ringing"].append({
                "sample": r["sample"], "reference": r["reference"], "Me_mm": r["Me_mm"],
                "ring_rms_mm": r["ring_rms_mm"], "capacity_use_max": r["capacity_use_max"],
                "m_scale": p["scale.m"], "beta_e_scale": p["scale.beta_e"],
                "tau_v": p["plant.tau_v"]})  # fmt: skip
    for ref in sorted({r["reference"] for r in mine}):
        f = [r for r in mine if r["reference"] == ref and r["feasible"]]
        me = np.array([r["Me_mm"] for r in f])
        near = np.array([r["capacity_use_max"] >= NEAR for r in f])
        p95 = float(np.percentile(me, 95))
        top = me >= p95
        out["tail"][ref] = {
            "p95_mm": p95, "runs": len(f), "near_limit_runs": int(near.sum()),
            "p95_below_limit_mm": float(np.percentile(me[~near], 95)) if (~near).any() else None,
            "p95_near_limit_mm": float(np.percentile(me[near], 95)) if near.any() else None,
            "top5pc_near_limit": f"{int((top & near).sum())} of {int(top.sum())}",
        }  # fmt: skip
        med = float(np.median(me)) if len(me) else float("nan")
        thr = RECOVERY_FACTOR * med
        inf = [r for r in mine if r["reference"] == ref and not r["feasible"]
               and r["recovery_mm"] is not None]  # fmt: skip
        miss = [r for r in inf if r["recovery_mm"] >= thr]
        out["recovery_misses"][ref] = {
            "threshold_mm": thr, "measured": len(inf), "missed": len(miss),
            "of_them_diverged": sum(r["diverged"] for r in miss),
            "of_them_within_10pc": sum(r["recovery_mm"] < 1.1 * thr for r in miss),
            "capacity_use_max": sorted(round(r["capacity_use_max"], 2) for r in miss),
        }  # fmt: skip
    for r in rows:
        if r["feasible"] and r["diverged"]:
            d = out["diverged"].setdefault(r["controller"], {"unstable": 0, "Me_over_5mm": 0,
                                                             "samples": set()})  # fmt: skip
            d["unstable" if (r["nonfinite"] or r["end_stop"]) else "Me_over_5mm"] += 1
            d["samples"].add(r["sample"])
    for d in out["diverged"].values():
        d["samples"] = sorted(d["samples"])
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if not 1 <= len(args) <= 2:
        print("usage: python -m ehss_sim.robustness_tails DIR [LAW]", file=sys.stderr)
        return 2
    d = Path(args[0])
    seed = json.loads((d / "robustness.json").read_text())["seed"]
    rows = json.loads((d / "runs.json").read_text())
    print(json.dumps(tails(rows, seed, *args[1:]), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
