"""Figures of a robustness study (matplotlib, Agg): where each law breaks.

- ``distributions.png``: per reference, M_e of every run per controller (box plot,
  log axis; diverged runs drawn at the top edge as red crosses), feasible runs (the
  valve can deliver the reference, ehss_sim.feasibility) and infeasible runs side by
  side (blue / orange boxes);
- ``me_vs_<reference>.png``: M_e against each drawn parameter, one panel per
  parameter, one colour per controller.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ehss_sim.robustness import DIVERGED_MM, Study


def _me(rows: list[dict[str, Any]], ctrl: str, ref: str, feasible: bool | None = None
        ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    rs = [r for r in rows if r["controller"] == ctrl and r["reference"] == ref
          and (feasible is None or r.get("feasible", True) == feasible)]  # fmt: skip
    me = np.array([r["Me_mm"] if math.isfinite(r["Me_mm"]) else np.nan for r in rs])
    return me, np.array([r["sample"] for r in rs])


def plot_study(study: Study, out_dir: Path) -> list[str]:
    out_dir.mkdir(parents=True, exist_ok=True)
    refs, ctrls = study.references, study.controllers
    paths = []
    fig, axes = plt.subplots(len(refs), 1, figsize=(9, 2.6 * len(refs)), squeeze=False)
    for ax, ref in zip(axes[:, 0], refs, strict=True):
        top = DIVERGED_MM
        for c in ctrls:
            me, _ = _me(study.rows, c, ref)
            if np.isfinite(me).any():
                top = max(top, float(np.nanmax(me)))
        for side, (feas, colour) in enumerate(((True, "tab:blue"), (False, "tab:orange"))):
            data, pos = [], []
            for j, c in enumerate(ctrls):
                me, _ = _me(study.rows, c, ref, feas)
                data.append(me[np.isfinite(me)])
                pos.append(j + 1 + (side - 0.5) * 0.36)
                n_bad = int(np.sum(~np.isfinite(me) | (me > DIVERGED_MM)))
                if n_bad:
                    ax.plot([pos[-1]], [top * 1.5], "x", color=colour)
                    ax.annotate(f"{n_bad}", (pos[-1], top * 1.5), fontsize=7, color=colour)
            bp = ax.boxplot(data, positions=pos, widths=0.32, whis=(5, 95), showfliers=True,
                            patch_artist=True, manage_ticks=False)  # fmt: skip
            for b in bp["boxes"]:
                b.set_facecolor(colour)
                b.set_alpha(0.5)
            ax.plot([], [], "s", color=colour, label="feasible" if feas else "infeasible")
        ax.set_xticks(range(1, len(ctrls) + 1), ctrls)
        ax.legend(fontsize=7, loc="lower right")
        ax.set_yscale("log")
        ax.axhline(DIVERGED_MM, color="r", lw=0.6, ls=":")
        ax.set_ylabel("M_e [mm]")
        ax.set_title(f"{ref}: {len(study.samples)} plants (whiskers 5-95 %; x: diverged "
                     "runs, feasible blue / infeasible orange)", fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    p = out_dir / "distributions.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(str(p))

    names = sorted({k for s in study.samples for k in s.params})
    by_index = {s.index: s for s in study.samples}
    ncol = 4
    nrow = math.ceil(len(names) / ncol)
    for ref in refs:
        fig, axes = plt.subplots(nrow, ncol, figsize=(13, 2.8 * nrow), squeeze=False)
        for ax, name in zip(axes.flat, names, strict=False):
            for c in ctrls:
                me, idx = _me(study.rows, c, ref)
                x = np.array([by_index[i].params[name] for i in idx])
                ax.scatter(x, np.where(np.isfinite(me), me, np.nan), s=6, label=c, alpha=0.7)
            ax.set_yscale("log")
            ax.set_title(name, fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=6, markerscale=2)
        fig.suptitle(f"M_e [mm] against each drawn parameter, {ref}")
        fig.tight_layout()
        p = out_dir / f"me_vs_{ref}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(str(p))
    return paths
