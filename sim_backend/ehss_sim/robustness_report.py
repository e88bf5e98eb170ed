"""The Markdown tables of docs/robust-control.md, from the stored study outputs:

    python -m ehss_sim.robustness_report docs/results/data/robustness.json
    python -m ehss_sim.robustness_report docs/results/data/commissioned.json

A file is either what tools/docgen/run_bench.py stored (the command's JSON under
"result") or the command's JSON itself; `ehss-rt robustness` and `ehss-rt
commissioned-vs-robust` outputs are told apart by their keys. Nothing is computed here
but the layout (and, for the commissioned study, the per-reference ratio summary).
"""

from __future__ import annotations

import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

LAWS = ("proposed", "proposed-tuned", "proposed-robust", "pid-tuned", "dsc-tuned", "nn-tuned",
        "pid-robust", "dsc-robust", "nn-robust", "pid", "dsc", "nn")  # fmt: skip


def _pc(x: Any) -> str:
    return "--" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f} %"


def _mm(x: Any) -> str:
    return "--" if x is None or not math.isfinite(x) else f"{x:.3f}"


def study_tables(d: dict[str, Any]) -> str:
    """Feasible / infeasible split per law and reference, then the robust targets."""
    by = {(s["controller"], s["reference"]): s for s in d["summary"]}
    laws = [c for c in LAWS if c in d["controllers"]]
    out = ["Feasible runs: median / p95 M_e [mm], diverged, ringing; infeasible runs: "
           "diverged, ringing, recovered.", "",
           "| reference (feasible / infeasible runs) | law | feasible: median / p95 [mm] | "
           "diverged | rings | infeasible: diverged | rings | recovered |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in d["references"]:
        for c in laws:
            s = by[(c, r)]
            f, i, rec = s["feasible"], s["infeasible"], s["recovery"]
            rf = rec["recovered_frac"]
            rs = "--" if rf is None or rf != rf else f"{100 * rf:.1f} % of {rec['measured_runs']}"
            out.append(f"| {r} ({f['runs']} / {i['runs']}) | {c} | {_mm(f['Me_mm']['median'])} "
                       f"/ {_mm(f['Me_mm']['p95'])} | {_pc(f['diverged_frac'])} | "
                       f"{_pc(f['ringing_frac'])} | {_pc(i['diverged_frac'])} | "
                       f"{_pc(i['ringing_frac'])} | {rs} |")  # fmt: skip
    out += ["", "| target | reference | met | numbers |", "|---|---|---|---|"]
    for t in d["targets"]:
        if "feasible" not in t["target"] and "infeasible" not in t["target"]:
            continue
        nums = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                         for k, v in t.items() if k not in ("target", "reference", "met"))
        out.append(f"| {t['target']} | {t['reference']} | "
                   f"{'met' if t['met'] else '**missed**'} | {nums} |")  # fmt: skip
    return "\n".join(out)


def commissioned_tables(d: dict[str, Any]) -> str:
    """Per plant and reference: M_e three ways, the winner and why; then per reference."""
    out = ["| plant | reference | feasible | commissioned | family | family, identified "
           "[nominal] | winner | why (where commissioned loses) |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in d["rows"]:
        if "runs" not in r:
            out.append(f"| {r['sample']} | all | | | | | -- | chain failed: {r.get('error')} |")
            continue
        for ref, w in r["runs"].items():
            v = r["verdict"][ref]
            out.append(f"| {r['sample']} | {ref} | {'yes' if w['family']['feasible'] else 'no'}"
                       f" | {_mm(w['commissioned']['Me_mm'])} | {_mm(w['family']['Me_mm'])} | "
                       f"{_mm(w['family-identified']['Me_mm'])} | {v['winner']} | {v['why']} |")
    out += ["", "| reference | plants | median M_e: commissioned / family / family, identified "
            "[nominal] [mm] | commissioned wins | median ratio commissioned / family |",
            "|---|---|---|---|---|"]  # fmt: skip
    for s in d["summary"]:
        m = s["median_Me_mm"]
        ratios = sorted(r["verdict"][s["reference"]]["ratio"] for r in d["rows"] if "runs" in r)
        med = statistics.median(ratios) if ratios else math.nan
        out.append(f"| {s['reference']} | {s['plants']} | {_mm(m['commissioned'])} / "
                   f"{_mm(m['family'])} / {_mm(m['family-identified'])} | "
                   f"{s['commissioned_wins']} of {s['plants']} | {med:.2f} |")  # fmt: skip
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m ehss_sim.robustness_report FILE.json", file=sys.stderr)
        return 2
    d = json.loads(Path(args[0]).read_text())
    d = d.get("result", d)
    print(commissioned_tables(d) if "rows" in d and "law" in d else study_tables(d))
    return 0


if __name__ == "__main__":
    sys.exit(main())
