"""`ehss-rt robustness`: Monte Carlo over a family of true plants.

Each sample draws a true plant, load and sensor noise from a box (TOML; the default is
ehss_sim/data/robustness_box.toml) laid over a base scenario, while every controller
keeps the paper's nominal model; every controller then runs every reference on it,
through `batch.run_case_compiled` (study.run_case with its trajectory periods compiled,
equal to it sample for sample: the service's start-up, period and kernels), with
the run durations and index windows of `compare` (study.SUITES["all"]).

Reproducible: sample i is drawn by numpy.random.default_rng([seed, i]) in a fixed order
of the box's keys, and its sensor-noise seed is derived from (seed, i), so a sample's
plant does not depend on how many samples there are, nor on the executor or job count;
results come back in task order whatever order workers finish in.

Per run (`run_task`, executed in a worker): M_e, mu, sigma [mm] on the index window and
two detectors:
- diverged: a non-finite error or command, the piston beyond an end stop (y outside
  [y_min, y_max] of the true plant at any period), or M_e > DIVERGED_MM = 5 mm;
- ringing: sustained oscillation of e above the reference's band. The index window is
  cut into RING_SEGMENTS = 4 equal parts; in each, the RMS of e's Fourier components at
  or above f_lo = max(RING_F_MIN = 5 Hz, 4 x the reference's highest frequency) is
  computed (mean removed, Parseval). A part oscillates when that RMS exceeds both
  RING_RMS_MM = 0.02 mm and RING_REL = 0.25 of the part's whole RMS error (more than
  6 % of the error's energy outside the reference's band: a tracking lag or a flow
  limit stays in the band, an oscillation does not). A run rings when at least
  RING_MIN_SEGMENTS = 3 of the 4 parts oscillate: a transient after a step or a load
  jump lives in one part, an oscillation that does not die out in all of them.
  (Calibrated on draws of the default box: PID's out-of-band share is 0.02-0.17, the
  backstepping laws' 0.3-0.95 where they visibly ring at 4-15 Hz.)

Per run also: whether the plant can follow the reference at all (ehss_sim.feasibility:
the valve's capacity at the instantaneous load pressure, `run_feasibility`) and, on an
infeasible run, the error after each infeasible stretch (recovery).

Per controller and reference (`summarise`): median / p95 / max of the three indices,
the fractions of diverging and ringing runs, the same for feasible and for infeasible
runs apart, the recovered fraction of infeasible runs, and the worst samples (largest
M_e) with their parameters and the `ehss-rt simulate` command that replays one exactly.
`check_robust_targets` judges the robust-control targets (docs/robust-control.md).
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ehss_rt.config import ConfigError, read_toml
from ehss_rt.model import HydraulicParams
from ehss_rt.scenario import (
    SCENARIO_NAMES,
    DisturbanceConfig,
    PlantConfig,
    SensorConfig,
    deep_merge,
)  # fmt: skip
from ehss_sim import feasibility
from ehss_sim.batch import run_case_compiled
from ehss_sim.study import CONTROLLERS, EXTRA_CONTROLLERS, SUITES, RunCase, build_config

DIVERGED_MM = 5.0
RING_SEGMENTS = 4
RING_MIN_SEGMENTS = 3
RING_F_MIN = 5.0  # [Hz]
RING_RMS_MM = 0.02
RING_REL = 0.25
WORST = 3  # worst samples listed per controller and reference
RECOVERY_S = 0.5  # [s] after an infeasible stretch, the error must be back by then
RECOVERY_MIN_S = 0.1  # [s] shortest post-stretch window that counts as a measurement
RECOVERY_FACTOR = 2.0  # back = under this x the feasible runs' median M_e
REFERENCES: tuple[str, ...] = tuple(SUITES["all"])
# highest frequency in each paper reference [Hz] (presets in ehss_rt.reference); a
# square's is its fundamental: its edges' harmonics are transients the 4-part test
# leaves out
REF_BAND_HZ: dict[str, float] = {
    "sim-multisine": 12.5 / (2 * math.pi),
    "sim-square": 1 / 4.0,
    "exp-sine": 1.0,
    "exp-square": 1 / 2.0,
    "exp-multisine": 0.45 * math.pi / (2 * math.pi),
}
BOX_SECTIONS = ("scale", "plant", "disturbance", "sensor")
_STEP_KEYS = ("step_dF", "step_t")  # [disturbance]: one load step, drawn


# --- the box --------------------------------------------------------------------------
@dataclass(frozen=True)
class Box:
    """Intervals per section (see the default TOML); `source` names the file."""

    base_scenario: str
    ranges: dict[str, dict[str, tuple[float, float]]]
    source: str

    def entries(self) -> list[tuple[str, str]]:
        """(section, key) in the fixed draw order."""
        return [(sec, k) for sec in BOX_SECTIONS for k in sorted(self.ranges.get(sec, {}))]


def default_box_path() -> Path:
    return Path(str(resources.files("ehss_sim").joinpath("data", "robustness_box.toml")))


def _allowed(section: str) -> set[str]:
    return {
        "scale": set(HydraulicParams.model_fields),
        "plant": set(PlantConfig.model_fields),
        "disturbance": set(DisturbanceConfig.model_fields) - {"steps"} | set(_STEP_KEYS),
        "sensor": set(SensorConfig.model_fields) - {"seed", "load_cell"},
    }[section]


def load_box(path: str | Path | None = None) -> Box:
    """Read and check a box TOML (one ConfigError naming the bad key otherwise)."""
    p = Path(path) if path is not None else default_box_path()
    data = read_toml(p)
    base = data.pop("base_scenario", "uncertain")
    if base not in SCENARIO_NAMES:
        raise ConfigError(f"{p}: base_scenario: unknown {base!r}; known: {list(SCENARIO_NAMES)}")
    ranges: dict[str, dict[str, tuple[float, float]]] = {}
    for sec, table in data.items():
        if sec not in BOX_SECTIONS or not isinstance(table, dict):
            raise ConfigError(f"{p}: unknown section [{sec}]; known: {list(BOX_SECTIONS)}")
        for k, v in table.items():
            if k not in _allowed(sec):
                raise ConfigError(f"{p}: {sec}.{k}: not a parameter of [{sec}]")
            ok = (isinstance(v, list) and len(v) == 2
                  and all(isinstance(x, int | float) and math.isfinite(x) for x in v))  # fmt: skip
            if not ok or v[0] > v[1]:
                raise ConfigError(f"{p}: {sec}.{k}: expected [low, high], got {v!r}")
            ranges.setdefault(sec, {})[k] = (float(v[0]), float(v[1]))
    steps = set(ranges.get("disturbance", {})) & set(_STEP_KEYS)
    if steps and steps != set(_STEP_KEYS):
        raise ConfigError(f"{p}: disturbance: give both {_STEP_KEYS} or neither")
    box = Box(base, ranges, str(p))
    draw_samples(box, 1, 0)[0].config()  # a box that cannot make a valid plant: now
    return box


# --- samples ---------------------------------------------------------------------------
@dataclass
class Sample:
    """One true plant of the family: the drawn values and the config overlay."""

    index: int
    params: dict[str, float]  # "section.key" -> drawn value
    overlay: dict[str, Any]
    base_scenario: str

    def config(self) -> Any:
        return build_config(self.base_scenario, self.overlay, f"robustness sample {self.index}")


def draw_samples(box: Box, n: int, seed: int, first: int = 0) -> list[Sample]:
    """Samples first .. first + n - 1; sample i depends on (box, seed, i) only."""
    nominal = HydraulicParams().model_dump()
    out = []
    for i in range(first, first + n):
        rng = np.random.default_rng([seed, i])
        params: dict[str, float] = {}
        overlay: dict[str, Any] = {}
        for sec, k in box.entries():
            lo, hi = box.ranges[sec][k]
            x = float(rng.uniform(lo, hi))
            params[f"{sec}.{k}"] = x
            if sec == "scale":
                overlay.setdefault("plant", {})[k] = x * nominal[k]
            elif k not in _STEP_KEYS:
                overlay.setdefault(sec, {})[k] = x
        if "disturbance.step_t" in params:
            step = {"t": params["disturbance.step_t"], "dF": params["disturbance.step_dF"]}
            overlay.setdefault("disturbance", {})["steps"] = [step]
        # the sample's own sensor-noise stream (a 31-bit seed from (seed, i))
        overlay.setdefault("sensor", {})["seed"] = int(rng.integers(0, 2**31 - 1))
        out.append(Sample(i, params, overlay, box.base_scenario))
    return out


# --- one run ---------------------------------------------------------------------------
@dataclass
class Task:
    """One controller on one reference on one sampled plant; picklable."""

    sample: int
    overlay: dict[str, Any]
    base_scenario: str
    reference: str
    controller: str
    duration: float = 0.0  # 0: compare's duration for this reference
    t_start: float | None = None

    def case(self) -> RunCase:
        dur, t0 = SUITES["all"].get(self.reference, (10.0, 0.0))
        d = self.duration or dur
        ts = self.t_start if self.t_start is not None else min(t0, 0.5 * d)
        return RunCase(self.base_scenario, self.reference, self.controller, d, self.overlay,
                       f"robustness sample {self.sample}", t_start=ts)  # fmt: skip


def ringing(e: np.ndarray, dt: float, f_lo: float) -> tuple[bool, float]:
    """(rings, the out-of-band RMS [mm] of the RING_MIN_SEGMENTS-th most oscillating
    part): see the module docstring."""
    n = len(e) // RING_SEGMENTS
    if n < 16:
        return False, 0.0
    f = np.fft.rfftfreq(n, dt)
    hits, levels = 0, []
    for j in range(RING_SEGMENTS):
        seg = e[j * n : (j + 1) * n]
        seg = seg - seg.mean()
        X = np.fft.rfft(seg)
        # Parseval for a real signal: one-sided bins count twice
        hf = math.sqrt(2.0 * float(np.sum(np.abs(X[f >= f_lo]) ** 2))) / n * 1e3
        total = math.sqrt(float(np.mean(seg**2))) * 1e3
        hits += hf > RING_RMS_MM and hf > RING_REL * total
        levels.append(hf)
    return hits >= RING_MIN_SEGMENTS, sorted(levels, reverse=True)[RING_MIN_SEGMENTS - 1]


def run_task(task: Task) -> dict[str, Any]:
    """Run one task (the compiled runner, ehss_sim.batch, = run_case sample for sample);
    indices and detectors only (a few numbers back from a worker)."""
    c0 = time.process_time()
    case = task.case()
    cfg = build_config(case.scenario, case.overlay, case.source)
    res = run_case_compiled(case, config=cfg)
    ind = res.indices
    t = np.asarray(res.t)
    y = np.asarray(res.y)
    e = y - np.asarray(res.xd)
    win = e[t >= case.t_start]
    end_stop = bool(len(y) and (np.nanmax(y) > cfg.plant.y_max or np.nanmin(y) < cfg.plant.y_min))
    nonfinite = bool(ind["diverged"] or ind["nonfinite"] or not np.isfinite(e).all())
    Me = ind["Me_mm"] if not nonfinite else math.inf
    f_lo = max(RING_F_MIN, 4.0 * REF_BAND_HZ.get(task.reference, 1.0))
    rings, ring_level = (False, math.nan) if nonfinite else ringing(win, case.dt, f_lo)
    feas = run_feasibility(case, cfg, t, e)
    return {
        "sample": task.sample,
        "reference": task.reference,
        "controller": task.controller,
        **feas,
        "Me_mm": Me,
        "mu_mm": ind["mu_mm"] if not nonfinite else math.inf,
        "sigma_mm": ind["sigma_mm"] if not nonfinite else math.inf,
        "du_mean_V": ind["du_mean_V"],
        "diverged": nonfinite or end_stop or Me > DIVERGED_MM,
        "nonfinite": nonfinite,
        "end_stop": end_stop,
        "rings": rings,
        "ring_rms_mm": ring_level,
        "W_end": res.W_end,
        "simulated_s": case.duration,
        "cpu_s": time.process_time() - c0,  # the whole task, on the worker's core
    }


# Demands already computed in this process, by their inputs: a study's runs share a few
# plants and references (gain-bounds: hundreds of gain sets, one plant and reference),
# and sampling the reference point by point took 83 % of such a study's time.
_DEMANDS: dict[bytes, feasibility.Demand] = {}
_DEMANDS_MAX = 32


def _demand(cfg: Any, spec: dict[str, Any], t: np.ndarray, offset: float) -> feasibility.Demand:
    """feasibility.demand for the run's plant, load, reference and window, computed once
    per process for the same inputs (the result is only read)."""
    h = hashlib.sha256(json.dumps([cfg.plant.model_dump(), cfg.disturbance.model_dump(), spec,
                                   cfg.controller.u_max, offset], sort_keys=True,
                                  default=repr).encode())  # fmt: skip
    h.update(np.ascontiguousarray(t, dtype=np.float64).tobytes())
    key = h.digest()
    d = _DEMANDS.get(key)
    if d is None:
        d = feasibility.demand(cfg.plant, cfg.disturbance, spec, t, cfg.controller.u_max,
                               offset)  # fmt: skip
        if len(_DEMANDS) >= _DEMANDS_MAX:
            del _DEMANDS[next(iter(_DEMANDS))]  # the oldest
        _DEMANDS[key] = d
    return d


def run_feasibility(case: RunCase, cfg: Any, t: np.ndarray, e: np.ndarray) -> dict[str, Any]:
    """Whether the plant can follow the reference in the run's index window
    (ehss_sim.feasibility: capacity use c(t) <= 1 everywhere), and the recovery after each
    infeasible stretch: the largest |e| [mm] over RECOVERY_S .. 2 RECOVERY_S after the
    stretch ends (cut at the next stretch and the run's end; stretches that leave less
    than RECOVERY_MIN_S of it are not measured). Controller-independent but for e."""
    ts = t  # reference time of each sample (run_case's T)
    win = ts >= case.t_start
    # plant time of sample k is t_plant0 + k dt = T_k + t_plant0 - dt (run_case's F_L)
    offset = (max(1, case.inactive_periods) + max(0, case.hold_periods) - 1) * case.dt
    d = _demand(cfg, case.reference_spec, ts[win], offset)
    bad = feasibility.stretches(ts[win], d.use)
    post = []
    t_end = float(ts[-1]) if len(ts) else 0.0
    for j, (_, b) in enumerate(bad):
        lo = b + RECOVERY_S
        hi = min(b + 2.0 * RECOVERY_S, bad[j + 1][0] if j + 1 < len(bad) else t_end)
        if hi - lo >= RECOVERY_MIN_S:
            sel = (ts >= lo) & (ts <= hi)
            post.append(float(np.max(np.abs(e[sel]))) * 1e3)
    n_bad = int(np.sum(d.use > 1.0))
    return {
        "feasible": not bad,
        "capacity_use_max": float(d.use.max()) if len(d.use) else 0.0,
        "infeasible_frac": n_bad / len(d.use) if len(d.use) else 0.0,
        "recovery_mm": max(post) if post else None,  # None: no stretch measurable (JSON null)
    }


# --- the study -------------------------------------------------------------------------
def map_tasks(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    executor: Executor | None = None,
    progress: bool = False,
    desc: str = "",
) -> list[Any]:
    """fn over items in order, locally or through any concurrent.futures-style executor
    (a process pool, Dask's client.get_executor(), ...), with a tqdm bar (ETA) if asked."""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc=desc, unit="run", smoothing=0.05)
    try:
        if executor is None:
            out = []
            for it in items:
                out.append(fn(it))
                if bar is not None:
                    bar.update()
            return out
        futures = [executor.submit(fn, it) for it in items]
        for _ in as_completed(futures):
            if bar is not None:
                bar.update()
        return [f.result() for f in futures]
    finally:
        if bar is not None:
            bar.close()


def make_tasks(
    samples: Iterable[Sample],
    references: Iterable[str],
    controllers: Iterable[str],
    duration: float = 0.0,
) -> list[Task]:
    refs, ctrls = list(references), list(controllers)
    return [
        Task(s.index, s.overlay, s.base_scenario, ref, c, duration)
        for s in samples
        for ref in refs
        for c in ctrls
    ]


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else math.nan


def replay_command(
    sample_file: str, reference: str, controller: str, scenario: str, duration: float
) -> str:
    cmd = (f"ehss-rt simulate --scenario {scenario} --config {sample_file} "
           f"--controller {controller} --reference {reference}")  # fmt: skip
    if duration != SUITES["all"].get(reference, (duration,))[0]:
        cmd += f" --duration {duration:g}"  # the study's own duration (and its window)
    return cmd


def _stats(rs: list[dict[str, Any]]) -> dict[str, Any]:
    """Distributions of the indices and the diverge / ring fractions of runs `rs`."""
    out: dict[str, Any] = {"runs": len(rs)}
    for key in ("Me_mm", "mu_mm", "sigma_mm"):
        x = np.array([r[key] for r in rs], dtype=float)
        out[key] = {"median": _pct(x, 50), "p95": _pct(x, 95),
                    "max": float(x.max()) if len(x) else math.nan}  # fmt: skip
    n = len(rs) or math.nan
    out["diverged_frac"] = sum(r["diverged"] for r in rs) / n
    out["ringing_frac"] = sum(r["rings"] for r in rs) / n
    return out


def summarise(
    rows: list[dict[str, Any]], samples: dict[int, Sample], sample_dir: str = "SAMPLE_DIR"
) -> list[dict[str, Any]]:
    """Per controller and reference: distributions, fractions, worst samples."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["reference"]), []).append(r)
    out = []
    for (ctrl, ref), rs in groups.items():
        stats: dict[str, Any] = {"controller": ctrl, "reference": ref, **_stats(rs)}
        feas = [r for r in rs if r.get("feasible", True)]
        infeas = [r for r in rs if not r.get("feasible", True)]
        stats["feasible"] = _stats(feas)
        stats["infeasible"] = _stats(infeas)
        # recovery: each infeasible run's post-stretch error against the feasible median
        thr = RECOVERY_FACTOR * stats["feasible"]["Me_mm"]["median"]
        rec = [r["recovery_mm"] for r in infeas if r.get("recovery_mm") is not None]
        stats["recovery"] = {
            "threshold_mm": thr, "measured_runs": len(rec),
            "recovered_frac": sum(x < thr for x in rec) / len(rec) if rec else math.nan,
        }  # fmt: skip
        worst = sorted(rs, key=lambda r: -r["Me_mm"])[:WORST]
        stats["worst"] = []
        for r in worst:
            s = samples[r["sample"]]
            path = f"{sample_dir}/sample_{s.index:04d}.toml"
            stats["worst"].append({
                "sample": s.index, "Me_mm": r["Me_mm"], "diverged": r["diverged"],
                "rings": r["rings"], "params": s.params, "config_file": path,
                "command": replay_command(path, ref, ctrl, s.base_scenario, r["simulated_s"]),
            })  # fmt: skip
        out.append(stats)
    return out


def check_targets(summary: list[dict[str, Any]], references: Sequence[str]) -> list[dict[str, Any]]:
    """The issue's targets on this study's numbers (met: True/False, None when the
    controllers or references it needs were not run)."""
    by = {(s["controller"], s["reference"]): s for s in summary}

    def p95(c: str, r: str) -> float:
        return by[(c, r)]["Me_mm"]["p95"]

    out = []
    for ref in references:
        need = [(c, ref) for c in ("proposed-tuned", "pid-tuned", "dsc-tuned", "nn-tuned")]
        if all(k in by for k in need):
            p = p95("proposed-tuned", ref)
            met = (by[("proposed-tuned", ref)]["diverged_frac"] == 0.0
                   and p <= 0.5 * p95("pid-tuned", ref) and p <= p95("dsc-tuned", ref)
                   and p <= p95("nn-tuned", ref))  # fmt: skip
            out.append({"target": "proposed-tuned: no divergence, p95 M_e <= 0.5 pid-tuned, "
                        "<= dsc-tuned, <= nn-tuned", "reference": ref, "met": met,
                        "proposed_tuned_p95_mm": p,
                        "diverged_frac": by[("proposed-tuned", ref)]["diverged_frac"],
                        **{f"{c}_p95_mm": p95(c, ref) for c in
                           ("pid-tuned", "dsc-tuned", "nn-tuned")}})  # fmt: skip
        if ("proposed", ref) in by:
            s = by[("proposed", ref)]
            out.append({"target": "proposed (paper gains): no divergence, ringing < 1 %",
                        "reference": ref, "met": s["diverged_frac"] == 0.0
                        and s["ringing_frac"] < 0.01, "diverged_frac": s["diverged_frac"],
                        "ringing_frac": s["ringing_frac"]})  # fmt: skip
        if "sine" in ref:
            best = [by[(c, ref)]["Me_mm"]["p95"] for c in ("proposed", "proposed-tuned")
                    if (c, ref) in by]  # fmt: skip
            if best:
                out.append({"target": "best proposed variant p95 M_e <= 0.3 mm",
                            "reference": ref, "met": min(best) <= 0.3,
                            "best_p95_mm": min(best)})  # fmt: skip
    out += check_robust_targets(summary, references)
    return out


def check_robust_targets(
    summary: list[dict[str, Any]], references: Sequence[str]
) -> list[dict[str, Any]]:
    """The robust-control targets, on feasible runs (docs/robust-control.md): no -tuned
    law nor proposed-robust diverges; proposed-robust rings in < 2 %, median M_e <= 1.1x
    proposed-tuned's, p95 <= 0.5x pid-tuned's, sines p95 <= 0.3 mm; recovery after
    infeasible stretches in >= 95 % of the measured infeasible runs."""
    by = {(s["controller"], s["reference"]): s for s in summary}
    out: list[dict[str, Any]] = []

    def add(target: str, ref: str, met: bool, **kw: Any) -> None:
        out.append({"target": target, "reference": ref, "met": bool(met), **kw})

    judged = [c for c, _ in by if c.endswith("-tuned") or c == "proposed-robust"]
    for ref in references:
        for c in dict.fromkeys(judged):
            if (c, ref) in by:
                f = by[(c, ref)]["feasible"]
                add(f"{c}: feasible runs never diverge", ref,
                    f["runs"] > 0 and f["diverged_frac"] == 0.0, feasible_runs=f["runs"],
                    diverged_frac=f["diverged_frac"])  # fmt: skip
        if ("proposed-robust", ref) not in by:
            continue
        s = by[("proposed-robust", ref)]
        f = s["feasible"]
        med, p95 = f["Me_mm"]["median"], f["Me_mm"]["p95"]
        add("proposed-robust: rings in < 2 % of feasible runs", ref,
            f["ringing_frac"] < 0.02, ringing_frac=f["ringing_frac"])  # fmt: skip
        if ("proposed-tuned", ref) in by:
            mt = by[("proposed-tuned", ref)]["feasible"]["Me_mm"]["median"]
            add("proposed-robust: feasible median M_e <= 1.1x proposed-tuned's", ref,
                med <= 1.1 * mt, median_mm=med, proposed_tuned_median_mm=mt)  # fmt: skip
        if ("pid-tuned", ref) in by:
            pp = by[("pid-tuned", ref)]["feasible"]["Me_mm"]["p95"]
            add("proposed-robust: feasible p95 M_e <= 0.5x pid-tuned's", ref,
                p95 <= 0.5 * pp, p95_mm=p95, pid_tuned_p95_mm=pp)  # fmt: skip
        if "sine" in ref:
            add("proposed-robust: feasible p95 M_e <= 0.3 mm", ref, p95 <= 0.3, p95_mm=p95)
        rec = s["recovery"]
        if rec["measured_runs"]:
            add("proposed-robust: back under 2x the feasible median within 0.5 s in >= 95 % "
                "of infeasible runs", ref, rec["recovered_frac"] >= 0.95, **rec)  # fmt: skip
    return out


@dataclass
class Study:
    """What `robustness` ran and found (the JSON is `as_dict`)."""

    box: Box
    seed: int
    samples: list[Sample]
    references: list[str]
    controllers: list[str]
    rows: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0

    def as_dict(self, sample_dir: str = "SAMPLE_DIR") -> dict[str, Any]:
        by_index = {s.index: s for s in self.samples}
        summary = summarise(self.rows, by_index, sample_dir)
        simulated = sum(r["simulated_s"] for r in self.rows)
        cpu = sum(r["cpu_s"] for r in self.rows)
        return {
            "box": {"file": self.box.source, "base_scenario": self.box.base_scenario,
                    "ranges": {s: {k: list(v) for k, v in t.items()}
                               for s, t in self.box.ranges.items()}},
            "seed": self.seed,
            "samples": len(self.samples),
            "references": self.references,
            "controllers": self.controllers,
            "summary": summary,
            "targets": check_targets(summary, self.references),
            "detectors": {"diverged_Me_mm": DIVERGED_MM, "ring_rms_mm": RING_RMS_MM,
                          "ring_rel": RING_REL,
                          "ring_f_min_hz": RING_F_MIN, "ring_segments": RING_SEGMENTS,
                          "ring_min_segments": RING_MIN_SEGMENTS},
            "simulated_s": simulated,
            "wall_s": self.wall_s,
            "realtime_factor": simulated / self.wall_s if self.wall_s > 0 else None,
            # CPU time of the tasks (set-up, run, indices, detectors) summed over workers:
            # the per-core speed, whatever the machine's load or the number of workers
            "cpu_s": cpu,
            "realtime_factor_per_core": simulated / cpu if cpu > 0 else None,
        }


def run_study(
    samples: int,
    box: Box | None = None,
    seed: int = 0,
    references: Sequence[str] = REFERENCES,
    controllers: Sequence[str] = CONTROLLERS,
    executor: Executor | None = None,
    progress: bool = False,
    duration: float = 0.0,
    overlay: dict[str, Any] | None = None,
) -> Study:
    """`overlay` (a config's TOML data, e.g. controller options) is laid under every
    sample's drawn values, and so is in its replay TOML."""
    box = box or load_box()
    bad = [r for r in references if r not in SUITES["all"]]
    if bad:
        raise ValueError(f"references: unknown {bad}; known: {list(SUITES['all'])}")
    known = (*CONTROLLERS, *EXTRA_CONTROLLERS)
    bad = [c for c in controllers if c not in known]
    if bad:
        raise ValueError(f"controllers: unknown {bad}; known: {list(known)}")
    drawn = draw_samples(box, samples, seed)
    if overlay:
        for smp in drawn:
            smp.overlay = deep_merge(overlay, smp.overlay)
        drawn[0].config()  # a bad key: one ConfigError now, not one per task
    tasks = make_tasks(drawn, references, controllers, duration)
    t0 = time.perf_counter()
    rows = map_tasks(run_task, tasks, executor, progress, desc="robustness")
    st = Study(box, seed, drawn, list(references), list(controllers), rows)
    st.wall_s = time.perf_counter() - t0
    return st


def write_sample_files(study: Study, out_dir: Path) -> None:
    """The worst samples' overlays as TOML, for `ehss-rt simulate --config`."""
    import tomli_w

    needed = {w["sample"] for s in summarise(study.rows, {x.index: x for x in study.samples})
              for w in s["worst"]}  # fmt: skip
    out_dir.mkdir(parents=True, exist_ok=True)
    for s in study.samples:
        if s.index in needed:
            head = (f"# robustness sample {s.index} (seed {study.seed}, box {study.box.source})\n"
                    f"# laid over the {s.base_scenario!r} scenario\n")  # fmt: skip
            (out_dir / f"sample_{s.index:04d}.toml").write_text(head + tomli_w.dumps(s.overlay))
