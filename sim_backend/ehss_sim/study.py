"""Offline closed-loop studies on the simulated plant: one run, and the paper's Table 1/2
comparison over references x controllers x scenarios.

`run_case` runs the service's own period (ehss_rt.period.Period: estimator, reference
selector, controller slot, Supervisor.limit) on the plant instead of a rig, with the
service's start-up (tests/integration/test_parity.py checks the two sample by sample):

- the plant at rest on x1d(0), valve null for `inactive_periods` (the estimator starts
  on the first sample), then `activate` (the law reset on a hold of the measured
  position, valve command 0), `hold_periods` periods holding, then `start`: the
  trajectory runs from the next period on, sampled at run time dt, 2 dt, ... (the
  service applies `start` at the end of a period; its first trajectory period is one
  period later);
- one period: plant.measure -> Period.observe -> Period.control (as `Period.steady`:
  no command comes) -> Supervisor.limit -> plant.step (dt = the config's loop period,
  1 ms by default; zero-order hold), as SimRig in lock-step. The supervisor's
  trips are left out: a run that diverges is reported as such (`diverged`), not
  nulled, so the comparison's indices stay what the laws do.

The controller only ever sees sampled, noisy, quantised measurements. The indices use
the true position (the service's host app uses the measured one: at 1 um quantisation
this moves M_e by < 1 um, see the parity test). Everything in the loop is plain floats;
arrays are made once at the end.
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Iterable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehss_rt.config import Config, config_from_dict
from ehss_rt.indices import tracking_indices
from ehss_rt.loop import LoopConfig
from ehss_rt.period import Period
from ehss_rt.reference import build_reference, step_height
from ehss_rt.reference.selector import Trajectory
from ehss_rt.rig import Measurement
from ehss_rt.scenario import SCENARIO_NAMES, deep_merge, scenario_sections
from ehss_rt.signals import RefSample
from ehss_rt.supervisor import Supervisor
from ehss_sim.plant import Plant

CONTROLLERS: tuple[str, ...] = (
    "pid",
    "pid-tuned",
    "dsc",
    "dsc-tuned",
    "nn",
    "nn-tuned",
    "proposed",
    "proposed-tuned",
)
# run when named (robustness, simulate), not by default (compare's table is the paper's)
EXTRA_CONTROLLERS: tuple[str, ...] = ("proposed-robust", "pid-robust", "dsc-robust", "nn-robust")

# The paper's signals per suite: run duration [s] (~2 periods of the slowest component of
# the fast signals, Fig. 4 shows 0-10 s; 2-4 square periods; half the 40 s joint period
# of exp-multisine) and the start of the index window [s]. The plant starts at rest on
# x1d(0), but the sines start at full speed (50 mm/s for sim-multisine): their first
# second is an initial-condition transient, not tracking, and is left out of the indices
# (the paper speaks of steady-state errors). The squares start at rest: window from 0.
SUITES: dict[str, dict[str, tuple[float, float]]] = {
    "sim": {"sim-multisine": (10.0, 1.0), "sim-square": (8.0, 0.0)},
    "exp": {"exp-sine": (5.0, 1.0), "exp-square": (8.0, 0.0), "exp-multisine": (20.0, 1.0)},
}
SUITES["all"] = {**SUITES["sim"], **SUITES["exp"]}


def build_config(scenario: str, overlay: dict[str, Any] | None = None, source: str = "") -> Config:
    """The scenario preset with a user's TOML data laid over it, validated as one Config
    (a bad key is one ConfigError naming it, e.g. ``plant.beta_e``)."""
    data = deep_merge(scenario_sections(scenario), overlay or {})
    return config_from_dict(data, source or f"scenario {scenario!r}")


@dataclass
class RunCase:
    """Everything one closed-loop run needs; picklable, so it can go to a worker process."""

    scenario: str
    reference: str | dict[str, Any]  # a registry name or a ReferenceConfig-like dict
    controller: str
    duration: float
    overlay: dict[str, Any] = field(default_factory=dict)  # TOML data over the preset
    source: str = ""  # where the overlay came from (for error messages)
    dt: float = 0.0  # the loop period [s]; 0: the overlay's [loop] rate_hz (1 kHz default)
    seed: int = 0
    record: bool = True  # keep the time series (False: indices only, for tuning)
    record_extra: bool = False  # also keep measured x, estimated x2 and F_L (for CSV)
    t_start: float = 0.0  # start of the index window [s]
    # the service's start-up (see module docstring): periods before `activate` (>= 1:
    # activate needs a measurement) and between `activate` and `start` (>= 0)
    inactive_periods: int = 1
    hold_periods: int = 1

    def __post_init__(self) -> None:
        # a rig's config tunes and simulates at the rate its loop runs: gains found at
        # 1 ms are not the gains for a 5 ms loop (a PID tuned at 1 kHz tripped velocity
        # when served at 200 Hz)
        if self.dt <= 0.0:
            rate = self.overlay.get("loop", {}).get("rate_hz", LoopConfig().rate_hz)
            self.dt = 1.0 / float(rate)

    @property
    def reference_spec(self) -> dict[str, Any]:
        return {"name": self.reference} if isinstance(self.reference, str) else self.reference

    @property
    def reference_name(self) -> str:
        return str(self.reference_spec.get("name"))


@dataclass
class RunResult:
    case: RunCase
    indices: dict[str, Any]  # ehss_rt.indices.Indices as a dict (+ "diverged")
    gains_source: str
    wall_s: float
    steps: int
    W_end: float = 0.0  # max |W_hat| at the run's end (Controller.adaptive_peak; 0: none)
    t: array = field(default_factory=lambda: array("d"))
    xd: array = field(default_factory=lambda: array("d"))
    y: array = field(default_factory=lambda: array("d"))
    x_meas: array = field(default_factory=lambda: array("d"))
    x2_hat: array = field(default_factory=lambda: array("d"))
    u: array = field(default_factory=lambda: array("d"))
    F_L: array = field(default_factory=lambda: array("d"))


@dataclass
class Started:
    """A case after the service's start-up: the objects its trajectory periods step."""

    cfg: Config
    plant: Plant
    core: Period
    sup: Supervisor
    ref: Any  # the case's Reference
    t_plant0: float  # plant time of the first trajectory period


def start_case(case: RunCase, config: Config | None = None) -> Started:
    """Build the run's objects and run the service's start-up on the plant (shared by
    `run_case` and the compiled runner, ehss_sim.batch)."""
    cfg = config if config is not None else build_config(case.scenario, case.overlay, case.source)
    dt = case.dt
    ref = build_reference(case.reference_spec)
    plant = Plant(cfg.plant, cfg.disturbance, cfg.sensor, seed=case.seed)
    r0 = RefSample()
    ref.sample(0.0, r0)
    plant.reset(r0.xd)  # at rest on the reference (SimRig.open: plant.reset(y0))
    sup = Supervisor(cfg.supervisor, dt)
    core = Period(cfg, dt, sup, case.controller)  # the service's period, on the plant
    meas = Measurement()
    measure, observe, control, pstep, limit = (
        plant.measure, core.observe, core.control, plant.step, sup.limit
    )

    # --- the service's start-up: inactive (valve null), activate, hold, start; period k
    # runs at loop time k dt, a command is applied at the end of the period it came in
    sup.transition("start")
    n_pre = max(1, case.inactive_periods)
    for _ in range(n_pre):
        measure(meas)
        observe(meas)
        pstep(0.0, dt)
    k = n_pre - 1
    core.activate(k * dt)  # hold the measured position, the law reset, valve at null
    sup.transition("activate")
    for _ in range(max(0, case.hold_periods)):
        k += 1
        measure(meas)
        observe(meas)
        pstep(limit(control(k * dt)), dt)
    core.start(Trajectory(ref, None, case.reference_spec, (0.0, 0.0, 0.0, 0.0)), k * dt)
    return Started(cfg, plant, core, sup, ref, plant.t)


def run_case(case: RunCase, config: Config | None = None) -> RunResult:
    """One closed-loop run. `config` skips building it from the case (tuning reuses one)."""
    st = start_case(case, config)
    plant, core, sup = st.plant, st.core, st.sup
    dt = case.dt
    n = round(case.duration / dt)
    ctrl = core.slot.ctrl
    meas = Measurement()
    measure, observe, pstep, limit = plant.measure, core.observe, plant.step, sup.limit
    t_plant0 = st.t_plant0  # plant time of the first trajectory period
    # The service's Supervisor.limit (|u|, slew) on every command. It cannot bind when
    # the controller saturates within u_max and one period's slew spans the whole range
    # (the defaults): then it is left out, the same maths ~1 % faster.
    limited = not (ctrl.u_max <= sup.u_max and sup.slew_step >= 2.0 * sup.u_max)

    # preallocated records; the loop below binds everything it calls to locals
    rec = case.record and case.record_extra
    m_rec = n if rec else 0
    T = array("d")  # run time (k + 1) dt: `start` came a period earlier
    T.frombytes((np.arange(1, n + 1, dtype=np.float64) * dt).tobytes())
    XD = array("d", bytes(8 * n))
    Y = array("d", bytes(8 * n))
    U = array("d", bytes(8 * n))
    XM = array("d", bytes(8 * m_rec))
    X2 = array("d", bytes(8 * m_rec))
    r, s = core.r, core.s
    steady = core.steady()  # no command comes: control is the trajectory and the law
    assert steady is not None  # a trajectory without an end, no switch pending
    sample, step = steady
    t0 = time.perf_counter()
    for k in range(n):
        measure(meas)
        observe(meas)
        sample(T[k], r)  # trajectory time: the loop's k dt less the start's t0
        u = step(s, r)
        if limited:
            u = limit(u)
        XD[k] = r.xd
        Y[k] = plant.y
        U[k] = u
        if rec:
            XM[k] = meas.x
            X2[k] = s.x2
        pstep(u, dt)
    wall = time.perf_counter() - t0

    ind = case_indices(case, T, Y, XD, U)
    ind["nonfinite"] = bool(ctrl.nonfinite)
    res = RunResult(case, ind, str(getattr(ctrl, "gains_source", "")), wall, n,
                    ctrl.adaptive_peak())
    if case.record:
        res.t, res.xd, res.y, res.u = T, XD, Y, U
    if rec:
        res.x_meas, res.x2_hat = XM, X2
        fl = plant.load_force
        res.F_L = array("d", (fl(t_plant0 + k * dt) for k in range(n)))
    return res


def case_indices(case: RunCase, T: Any, Y: Any, XD: Any, U: Any) -> dict[str, Any]:
    """The run's indices as a dict (+ "diverged", "Me_full_mm"); shared with the
    compiled runner (ehss_sim.batch)."""
    h = step_height(case.reference_spec)
    try:
        ind = tracking_indices(T, Y, XD, U, t_start=case.t_start, step_height=h).as_dict()
        ind["diverged"] = False
        ind["Me_full_mm"] = tracking_indices(T, Y, XD).Me_mm  # incl. the start-up window
    except ValueError:
        ind = {
            "Me_mm": math.inf, "mu_mm": math.inf, "sigma_mm": math.inf,
            "u_max_V": math.nan, "n": len(T), "du_mean_V": math.nan, "Me_norm": None,
            "mu_norm": None, "sigma_norm": None, "diverged": True, "Me_full_mm": math.inf,
        }  # fmt: skip
    return ind


def run_cases(cases: Iterable[RunCase], executor: Executor | None = None) -> list[RunResult]:
    """Run each case, in this process or through any concurrent.futures-style executor."""
    cases = list(cases)
    if executor is None:
        return [run_case(c) for c in cases]
    return list(executor.map(run_case, cases))


def suite_cases(
    suite: str,
    overlay: dict[str, Any] | None = None,
    source: str = "",
    controllers: Iterable[str] = CONTROLLERS,
    scenarios: Iterable[str] = SCENARIO_NAMES,
    duration: float | None = None,
    record: bool = True,
) -> list[RunCase]:
    """The comparison's runs: scenario x reference x controller (duration overrides all)."""
    if suite not in SUITES:
        raise ValueError(f"suite: unknown suite {suite!r}; known: {list(SUITES)}")
    ctrls = list(controllers)
    return [
        RunCase(sc, ref, c, duration if duration is not None else dur, overlay or {}, source,
                record=record, t_start=min(t_start, 0.5 * (duration or dur)))
        for sc in scenarios
        for ref, (dur, t_start) in SUITES[suite].items()
        for c in ctrls
    ]  # fmt: skip


def row(res: RunResult) -> dict[str, Any]:
    """One row of compare's JSON (the keys the issue fixes, then extras)."""
    i = res.indices
    return {
        "scenario": res.case.scenario,
        "reference": res.case.reference_name,
        "controller": res.case.controller,
        "Me_mm": i["Me_mm"],
        "mu_mm": i["mu_mm"],
        "sigma_mm": i["sigma_mm"],
        "u_max_V": i["u_max_V"],
        "du_mean_V": i["du_mean_V"],
        "Me_norm": i["Me_norm"],
        "mu_norm": i["mu_norm"],
        "sigma_norm": i["sigma_norm"],
        "duration_s": res.case.duration,
        "Me_full_mm": i["Me_full_mm"],
        "t_start_s": res.case.t_start,
        "diverged": i["diverged"],
        "gains_source": res.gains_source,
    }


def compare(
    suite: str,
    overlay: dict[str, Any] | None = None,
    source: str = "",
    executor: Executor | None = None,
    duration: float | None = None,
    controllers: Iterable[str] = CONTROLLERS,
) -> tuple[dict[str, Any], list[RunResult]]:
    """The Table 1/2 comparison. Returns (the JSON object, the runs for the figures).
    Gains: the paper's and config's, and the stored tuned ones; it never tunes."""
    cases = suite_cases(suite, overlay, source, controllers, duration=duration)
    for sc in SCENARIO_NAMES:  # validate the config once per scenario, before any run
        build_config(sc, overlay, source)
    t0, c0 = time.perf_counter(), time.process_time()
    results = run_cases(cases, executor)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    simulated = sum(r.case.duration for r in results)
    out = {
        "suite": suite,
        "rows": [row(r) for r in results],
        "simulated_s": simulated,
        "wall_s": wall,
        "realtime_factor": simulated / wall if wall > 0 else math.inf,
        "loop_wall_s": sum(r.wall_s for r in results),  # closed loops alone
        # CPU time of this process: on a shared, loaded machine wall_s includes time
        # the process waited for a core; with --jobs > 1 the workers' CPU is not in it
        "cpu_s": cpu,
        "realtime_factor_cpu": simulated / cpu if executor is None and cpu > 0 else None,
        "dt_s": results[0].case.dt if results else 1.0 / LoopConfig().rate_hz,
        "scenarios": list(SCENARIO_NAMES),
        "durations_s": {ref: (duration or d) for ref, (d, _) in SUITES[suite].items()},
    }
    return out, results
