"""Figures in the style of the paper's Fig. 4-6 (and 8-14): tracking, tracking error and
control signal, one curve per controller. Matplotlib with the Agg backend (no display);
the host application reuses these on recorded telemetry."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


@dataclass
class Series:
    """One controller's run: time [s], reference and position [m], valve input [V]."""

    label: str
    t: Sequence[float]
    xd: Sequence[float]
    y: Sequence[float]
    u: Sequence[float]


def plot_tracking(path: str | Path, title: str, runs: Sequence[Series]) -> Path:
    """Three stacked panels: x1d and x1 [mm]; e = x1 - x1d [mm]; u [V]. Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax1, ax2, ax3) = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    if runs:
        r0 = runs[0]
        ax1.plot(r0.t, np.asarray(r0.xd) * 1e3, "k--", lw=1.2, label="reference")
    for r in runs:
        t = np.asarray(r.t)
        y = np.asarray(r.y) * 1e3
        e = y - np.asarray(r.xd) * 1e3
        ax1.plot(t, y, lw=0.9, label=r.label)
        ax2.plot(t, e, lw=0.8, label=r.label)
        ax3.plot(t, r.u, lw=0.7, label=r.label)
    ax1.set_ylabel("position x1 [mm]")
    ax2.set_ylabel("tracking error e1 [mm]")
    ax3.set_ylabel("control signal u [V]")
    ax3.set_xlabel("time [s]")
    ax1.set_title(title)
    for ax in (ax1, ax2, ax3):
        ax.grid(True, lw=0.3)
    ax1.legend(fontsize=7, ncol=4, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
