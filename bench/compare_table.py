"""Render `ehss-rt compare --json` output as the README's markdown tables.

    ehss-rt compare --suite all --json > out/compare.json
    python bench/compare_table.py out/compare.json
"""

from __future__ import annotations

import json
import sys

ORDER = ("sim-multisine", "sim-square", "exp-sine", "exp-square", "exp-multisine")


def table(rows: list[dict], scenario: str) -> str:
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    refs = [x for x in ORDER if any(r["reference"] == x for r in rows)]
    by = {(r["scenario"], r["reference"], r["controller"]): r for r in rows}
    out = [
        "| reference | " + " | ".join(ctrls) + " |",
        "|---" * (len(ctrls) + 1) + "|",
    ]
    for ref in refs:
        cells = []
        for c in ctrls:
            r = by[(scenario, ref, c)]
            cells.append(f"{r['Me_mm']:.3f} / {r['mu_mm']:.3f} / {r['sigma_mm']:.3f}")
        out.append(f"| {ref} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(path: str) -> None:
    with open(path) as f:
        d = json.load(f)
    for scenario in dict.fromkeys(r["scenario"] for r in d["rows"]):
        print(f"**{scenario}** (M_e / mu / sigma, mm)\n")
        print(table(d["rows"], scenario) + "\n")
    print(
        f"simulated {d['simulated_s']:.0f} s in {d['wall_s']:.1f} s wall: "
        f"realtime_factor {d['realtime_factor']:.1f}"
    )


if __name__ == "__main__":
    main(sys.argv[1])
