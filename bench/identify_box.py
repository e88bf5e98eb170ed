"""Commissioning targets over sampled plants: identify each through the service on the
lock-step simulated rig, compare with the truth, and track with `proposed` on the
identified vs the paper's nominal (the commissioning targets; the results page
"Identification over sampled plants").

    python bench/identify_box.py --plants 10 --duration 30 --no-lag-every 2 \
        --json out/identify_box.json   # every second plant with no spool lag
    python bench/identify_box.py --table out/identify_box.json     # the Markdown tables
    python bench/identify_box.py --plants 2 --first 2 --step 3 --noise-repeats 26 \
        --duration 20 --json out/identify_noise.json   # interval coverage over noise

Plants: ehss_sim.commission.draw_plant(seed) for seed = 1..N (the robustness box without
the external load, noisy sensors). The targets: beta_e (c), Ctl, m, B, flow gain (Kq)
within 10 %, friction within 20 %, held-out validation >= 0.95 on position, and
M_e(identified nominal) <= 0.5 M_e(paper's nominal) on sim-multisine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

TOL = {"Kq": 0.10, "c": 0.10, "Ctl": 0.10, "m": 0.10, "B": 0.10, "Fc": 0.20}
SHOWN = ("Kq", "c", "Ctl", "m", "B", "K", "Fc", "tau")


def run(n: int, duration: float, first: int, no_lag_every: int = 0) -> dict:
    from ehss_sim.commission import commission_case, draw_plant

    rows = []
    t0 = time.perf_counter()
    for seed in range(first, first + n):
        truth = draw_plant(seed)
        if no_lag_every and seed % no_lag_every == 0:  # a fast valve: no spool lag at all
            truth["plant"].update(tau_v=0.0, substeps=1)
        row = commission_case(seed, duration=duration, truth=truth)
        rows.append(row)
        status = "error " + row["error"] if "error" in row else "ok"
        ratio = row.get("Me_ratio", float("nan"))
        print(f"plant {seed}: {status} ratio {ratio:.3f}", file=sys.stderr, flush=True)
    return {"command": "python " + " ".join(sys.argv), "duration_s": duration,
            "wall_s": time.perf_counter() - t0, "rows": rows}  # fmt: skip


def noise_repeats(seeds: list[int], k: int, duration: float) -> dict:
    """Each plant identified `k` times with the sensor noise seed varied (1000 seed + i):
    how often the truth lies outside the 95 % interval, and by how many half-widths."""
    from ehss_sim.commission import draw_plant, identify_case

    miss: dict[str, list[float]] = {p: [] for p in TOL}
    for seed in seeds:
        for i in range(k):
            truth = draw_plant(seed)
            truth["sensor"]["seed"] = 1000 * seed + i
            row, _ = identify_case(seed, duration, truth)
            for p in TOL:
                q = row["params"][p]
                miss[p].append(abs(q["value"] - q["truth"]) / q["half_width"])
            print(f"plant {seed} noise {i}: max miss "
                  f"{max(m[-1] for m in miss.values()):.2f}", file=sys.stderr, flush=True)
    every = [m for ms in miss.values() for m in ms]
    return {"command": "python " + " ".join(sys.argv), "plants": seeds, "repeats": k,
            "duration_s": duration, "estimates": len(every),
            "outside": sum(m > 1.0 for m in every), "max_half_widths": max(every),
            "outside_per_param": {p: sum(m > 1.0 for m in ms) for p, ms in miss.items()}}


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:+.2f} %"


def table(data: dict) -> str:
    rows = [r for r in data["rows"] if "params" in r]
    head = f"{len(rows)} of {len(data['rows'])} plants identified "
    out = [head + f"({data['duration_s']:g} s experiment each): `{data['command']}`", ""]
    out += ["| plant | param | truth | estimate | 95 % interval | error | in interval |",
            "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        for k in SHOWN:
            p = r["params"][k]
            out.append(f"| {r['seed']} | {k} | {p['truth']:.4g} | {p['value']:.4g} | "
                       f"+-{p['half_width']:.2g} | {_pct(p['rel_error'])} | "
                       f"{'yes' if p['within_interval'] else 'no'} |")  # fmt: skip
    out += ["", "| target | worst over plants | met on |", "|---|---|---|"]
    for k, tol in TOL.items():
        errs = [abs(r["params"][k]["rel_error"]) for r in rows]
        ok = sum(e <= tol for e in errs)
        out.append(f"| {k} within {tol:.0%} | {max(errs):.2%} | {ok}/{len(rows)} |")
    val = [r["validation"]["x"] for r in rows]
    out.append(f"| validation x >= 0.95 | {min(val):.4f} | "
               f"{sum(v >= 0.95 for v in val)}/{len(rows)} |")  # fmt: skip
    ratios = [r["Me_ratio"] for r in rows]
    out.append(f"| M_e ratio <= 0.5 | {max(ratios):.3f} | "
               f"{sum(x <= 0.5 for x in ratios)}/{len(rows)} |")  # fmt: skip
    cover = {k: sum(r["params"][k]["within_interval"] for r in rows) for k in SHOWN}
    out += ["", "Truth inside the 95 % interval: " + ", ".join(
        f"{k} {v}/{len(rows)}" for k, v in cover.items())]  # fmt: skip
    out += ["", "| plant | validation x / p1 / p2 | M_e identified [mm] | M_e paper [mm] | ratio |",
            "|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        v = r["validation"]
        out.append(f"| {r['seed']} | {v['x']:.4f} / {v['p1']:.4f} / {v['p2']:.4f} | "
                   f"{r['Me_identified_mm']:.3f} | {r['Me_paper_mm']:.3f} | "
                   f"{r['Me_ratio']:.3f} |")  # fmt: skip
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=10)
    ap.add_argument("--first", type=int, default=1, help="first plant seed")
    ap.add_argument("--step", type=int, default=1, help="plant seeds first, first+step, ...")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--no-lag-every", type=int, default=0, metavar="K",
                    help="plants whose seed is a multiple of K get no spool lag (tau_v = 0)")
    ap.add_argument("--noise-repeats", type=int, default=0,
                    help="identify each plant this many times with the noise varied")  # fmt: skip
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--table", default=None, help="print the README tables of this JSON")
    a = ap.parse_args()
    if a.table:
        print(table(json.loads(Path(a.table).read_text())))
        return 0
    if a.noise_repeats:
        seeds = list(range(a.first, a.first + a.step * a.plants, a.step))
        data = noise_repeats(seeds, a.noise_repeats, a.duration)
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps(data, indent=1))
        print(json.dumps(data, indent=1))
        return 0
    data = run(a.plants, a.duration, a.first, a.no_lag_every)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(data, indent=1))
    print(table(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
