"""Figures of a recorded run in the style of the paper's Fig. 8-14: tracking (x1d and y),
tracking error and control signal, on a shared time axis, in mm and V."""

from __future__ import annotations

from pathlib import Path

from ehss_rt.host.recorded_run import Recording


def plot_recording(rec: Recording, path: str | Path, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed on a rig PC or in CI
    import matplotlib.pyplot as plt

    t = rec.array("t")
    t = t - t[0] if len(t) else t
    ref_mm = rec.array("ref") * 1e3
    x_mm = rec.array("x") * 1e3
    e_mm = (rec.array("x") - rec.array("ref")) * 1e3
    u = rec.array("u")
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 8.0), sharex=True, constrained_layout=True)
    ax = axes[0]
    ax.plot(t, ref_mm, "k--", lw=1.2, label="reference $x_{1d}$")
    ax.plot(t, x_mm, "r-", lw=1.0, label="position $y$")
    ax.set_ylabel("position [mm]")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "tracking performance")
    axes[1].plot(t, e_mm, "b-", lw=0.8)
    axes[1].axhline(0.0, color="0.6", lw=0.6)
    axes[1].set_ylabel("tracking error $e_1$ [mm]")
    axes[2].plot(t, u, "g-", lw=0.8)
    axes[2].set_ylabel("control signal $u$ [V]")
    axes[2].set_xlabel("time [s]")
    for a in axes:
        a.grid(True, lw=0.4, alpha=0.6)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p
