"""The offline runner's trajectory periods as one compiled loop.

`run_case_compiled(case)` returns what `study.run_case(case)` returns, sample for sample
(tests/unit/test_batch.py checks it to rounding on every controller): the start-up
(`study.start_case`: the service's Period through inactive, activate, hold) runs on the
very objects run_case builds, then the trajectory periods run in `trajectory_loop` in
place of `Period.steady()`'s two calls, with the same kernels those objects call every
period in the service and in run_case:

    plant.sense_k -> estimator.eso_update_k -> (reference, sampled beforehand) ->
    controller kernel (kernels.pid_step / dsc_step / rbf_backstepping_step) ->
    Controller.step's non-finite guard and |u| <= u_max -> Supervisor.limit's |u| and
    slew (when they can bind) -> plant.plant_step_k

on the objects' own state (arrays, or scalars packed into arrays and written back), so
there is one implementation of each law, estimator and plant. What is not compiled:
the start-up, the reference (sampled into arrays by its own `sample_array`, numpy)
and the sensor noise (drawn by the plant's own generator, in its own block order).

tests/integration/test_parity.py ties run_case to the service; test_batch.py ties this
loop to run_case.
"""

from __future__ import annotations

import math
import time
from array import array

import numpy as np

from ehss_rt.config import Config
from ehss_rt.controllers import kernels as K
from ehss_rt.controllers.dsc import DSC
from ehss_rt.controllers.pid import PID
from ehss_rt.controllers.proposed import RBFBackstepping
from ehss_rt.estimator import eso_update_k
from ehss_rt.jit import njit
from ehss_sim.plant import Plant, plant_step_k, sense_k
from ehss_sim.study import RunCase, RunResult, case_indices, start_case

KIND_PID, KIND_DSC, KIND_RBF = 0, 1, 2
# numba's cache of trajectory_loop is keyed on this file only (ehss_rt.jit): a change of
# a kernel it calls (e.g. kernels.N_CONST, the RBF laws' options) needs its *.nbi/*.nbc
# deleted; tests/unit/test_robust_adaptive.py::test_compiled_runner_runs_the_options
# fails on such a stale cache
NOISE_BLOCK = 4096  # Plant.measure draws its normals in blocks of this size


@njit("float64(int64, float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
      "float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
      "float64[::1], "
      "float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], "
      "float64[::1], float64, float64)")  # fmt: skip
def trajectory_loop(
    kind: int, cc: np.ndarray, cs: np.ndarray, cW: np.ndarray, cP: np.ndarray,
    ec: np.ndarray, es: np.ndarray,
    pc: np.ndarray, ts: np.ndarray, dF: np.ndarray, ps: np.ndarray,
    noise: np.ndarray, XD: np.ndarray, XD1: np.ndarray,
    Y: np.ndarray, U: np.ndarray, XM: np.ndarray, X2: np.ndarray,
    lim: np.ndarray, flags: np.ndarray, A: float, dt: float,
) -> float:  # fmt: skip
    """len(XD) periods. cs/es/ps/lim are updated in place: controller state, estimator
    (x1_hat, x2_hat, a_hat, x3_prev), plant (t, y, v, PL, xv, u), limiter (controller
    u_max, use limit 0/1, supervisor u_max, slew step, u_last). flags[0] is set to 1
    when the controller returned a non-finite command. Returns the last command."""
    t, y, v, PL, xv = ps[0], ps[1], ps[2], ps[3], ps[4]
    p, vh, a, x3p = es[0], es[1], es[2], es[3]
    ucm = lim[0]
    use_limit = lim[1] != 0.0
    sum_ = lim[2]
    step = lim[3]
    last = lim[4]
    u = 0.0
    for k in range(len(XD)):
        # measure (Plant.measure)
        x, p1, p2 = sense_k(pc, y, PL, noise[4 * k], noise[4 * k + 1], noise[4 * k + 2])
        x3 = (p1 - p2) * A
        # estimate (StateEstimator.update)
        p, vh, a, x3p, x2 = eso_update_k(ec, p, vh, a, x3p, x, x3)
        xd = XD[k]
        xd1 = XD1[k]
        # control (Controller.step: the law, its non-finite guard, |u| <= u_max)
        if kind == KIND_RBF:
            u = K.rbf_backstepping_step(cc, cs, cW, cP, x, x2, x3, xd, xd1)
        elif kind == KIND_DSC:
            u, cs[0], cs[1] = K.dsc_step(cc, cs[0], cs[1], x, x2, x3, xd, xd1)
        else:
            u, cs[0], cs[1], cs[2] = K.pid_step(cc, cs[0], cs[1], cs[2], x, xd)
        if not math.isfinite(u):
            flags[0] = 1.0
            u = 0.0
        u = ucm if u > ucm else (-ucm if u < -ucm else u)
        if use_limit:  # Supervisor.limit: |u| and slew
            u = sum_ if u > sum_ else (-sum_ if u < -sum_ else u)
            if u > last + step:
                u = last + step
            elif u < last - step:
                u = last - step
            last = u
        Y[k] = y
        U[k] = u
        XM[k] = x
        X2[k] = x2
        # plant (Plant.step)
        um = pc[15]  # PC_UMAX
        up = um if u > um else (-um if u < -um else u)
        t, y, v, PL, xv = plant_step_k(pc, ts, dF, t, y, v, PL, xv, up, dt)
        ps[5] = up
    ps[0], ps[1], ps[2], ps[3], ps[4] = t, y, v, PL, xv
    es[0], es[1], es[2], es[3] = p, vh, a, x3p
    lim[4] = last
    return u


def _noise(plant: Plant, n: int) -> np.ndarray:
    """The 4 n normals Plant.measure would use next, in its block order."""
    rest = np.asarray(plant._noise[plant._ni :], dtype=np.float64)
    need = 4 * n - len(rest)
    blocks = [rest]
    while need > 0:
        b = plant._rng.standard_normal(NOISE_BLOCK)
        blocks.append(b)
        need -= NOISE_BLOCK
    return np.ascontiguousarray(np.concatenate(blocks)[: 4 * n])


def _controller_arrays(
    ctrl: object,
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    empty = np.zeros(0)
    if isinstance(ctrl, RBFBackstepping):
        return KIND_RBF, ctrl._c, ctrl._s, ctrl._W, ctrl._P
    if isinstance(ctrl, DSC):
        return KIND_DSC, ctrl._c, np.array([ctrl.x2c, ctrl.x3c]), empty, empty
    if isinstance(ctrl, PID):
        return KIND_PID, ctrl._c, np.array([ctrl.I, ctrl.D, ctrl.e_prev]), empty, empty
    raise TypeError(f"no compiled kernel for {type(ctrl).__name__}")


def run_case_compiled(case: RunCase, config: Config | None = None) -> RunResult:
    """`study.run_case` with the trajectory periods compiled (see module docstring)."""
    st = start_case(case, config)  # the service's start-up, on the same objects
    plant, core, sup = st.plant, st.core, st.sup
    dt = case.dt
    n = round(case.duration / dt)
    A = core.A
    est = core.estimator
    ctrl = core.slot.ctrl
    assert core.steady() is not None  # a trajectory without an end, no switch pending
    t_plant0 = st.t_plant0
    use_limit = not (ctrl.u_max <= sup.u_max and sup.slew_step >= 2.0 * sup.u_max)

    # --- the trajectory, compiled
    T = np.arange(1, n + 1, dtype=np.float64) * dt
    XD, XD1 = (np.ascontiguousarray(a, dtype=np.float64) for a in st.ref.sample_array(T))
    kind, cc, cs, cW, cP = _controller_arrays(ctrl)
    es = np.array([est.x1_hat, est.x2_hat, est.a_hat, est._x3_prev])
    ps = np.array([plant.t, plant.y, plant.v, plant.PL, plant.xv, plant.u])
    lim = np.array([ctrl.u_max, 1.0 if use_limit else 0.0, sup.u_max, sup.slew_step, sup.u_last])
    flags = np.zeros(1)
    Y, U, XM, X2 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    noise = _noise(plant, n)
    t0 = time.perf_counter()
    trajectory_loop(kind, cc, cs, cW, cP, est._c, es, plant._c, plant._ts, plant._dF, ps,
                    noise, XD, XD1, Y, U, XM, X2, lim, flags, A, dt)  # fmt: skip
    wall = time.perf_counter() - t0
    # write the state back to its owners
    plant.t, plant.y, plant.v, plant.PL, plant.xv, plant.u = (float(v) for v in ps)
    est.x1_hat, est.x2_hat, est.a_hat, est._x3_prev = (float(v) for v in es)
    if kind == KIND_DSC:
        ctrl.x2c, ctrl.x3c = float(cs[0]), float(cs[1])  # type: ignore[attr-defined]
    elif kind == KIND_PID:
        ctrl.I, ctrl.D, ctrl.e_prev = (float(v) for v in cs)  # type: ignore[attr-defined]
    ctrl.nonfinite = ctrl.nonfinite or bool(flags[0])
    sup.took_command(float(lim[4]))

    ind = case_indices(case, T, Y, XD, U)
    ind["nonfinite"] = bool(ctrl.nonfinite)
    res = RunResult(case, ind, str(getattr(ctrl, "gains_source", "")), wall, n,
                    ctrl.adaptive_peak())
    if case.record:
        res.t, res.xd, res.y, res.u = (array("d", a.tobytes()) for a in (T, XD, Y, U))
    if case.record and case.record_extra:
        res.x_meas, res.x2_hat = array("d", XM.tobytes()), array("d", X2.tobytes())
        fl = plant.load_force
        res.F_L = array("d", (fl(t_plant0 + k * dt) for k in range(n)))
    return res
