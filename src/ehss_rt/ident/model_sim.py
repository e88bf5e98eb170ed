"""The model the fit simulates: eq. (1)-(5) with a spool lag, Coulomb friction and a
constant load, integrated as the simulated plant integrates it (classic RK4, h <= 1 ms,
zero-order hold on u), for many parameter sets and data segments in one call, so that
one call gives the residuals for a whole finite-difference Jacobian. Each (set, segment)
trajectory is independent: the kernel integrates them one after the other in scalars,
compiled (ehss_rt.jit; the fit spends nearly all its time here).

Parameters (PARAMS, SI): the groups the measured x, P_L = p1 - p2 and u determine.

    Kq   flow gain Cd w Ksv / sqrt(rho)     Q_L = Kq s sqrt(Ps - sign(s) P_L)   eq. (1)-(2)
    c    4 beta_e / Vt                      P_L' = c (Q_L - A x' - Ctl P_L)      eq. (3)
    Ctl  total leakage
    m, B, K, Fc, F0                         m x'' = P_L A - K x - B x' - Fc tanh(x'/v_s) - F0
    tau  spool time constant                s' = (u - s) / tau  (s: spool in volts)

The spool is advanced exactly (s = u + (s0 - u) exp(-t/tau) over a period with u held),
so tau may go to 0 (eq. (1)'s static valve) without the RK4 stability limit. RK4's first
stage carries the first sixth of the step (weight h/6), so it sees the spool's mean over
[0, h/6], not its value at 0: for a lag much longer than the step the two agree, and as
tau -> 0 the whole step sees the new command, as the simulated plant's static valve does
(the value at 0, the previous command, would be a lag of about h/6 even at tau = 0).
"""

from __future__ import annotations

import math

import numpy as np

from ehss_rt.jit import njit

PARAMS = ("Kq", "c", "Ctl", "m", "B", "K", "Fc", "F0", "tau")
P = len(PARAMS)


def simulate(
    theta: np.ndarray,
    u: np.ndarray,
    x0: np.ndarray,
    const: dict[str, float],
    dt: float,
    feedback: tuple[float, np.ndarray, int, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """x and P_L at the sample instants, for every parameter set and segment.

    theta: (S, P) parameter sets (PARAMS order, SI); u: (G, N) the command per segment
    (or the excitation when `feedback` is given); x0: (4, G) or (4, S, G) start states
    (x, x', P_L, s) per segment; const: A, Ps, v_s, u_max. Returns (x, P_L), each
    (S, G, N): sample j is the state before u[:, j] is applied, as the rig measures it.

    feedback = (kp, xd, delay, u_pre): closed loop, the `sysid` law on the model's own
    position, c_j = clip(kp (xd_j - x_j) + u[:, j]), acting `delay` samples later (the
    rig's I/O dead time; u_pre: the inputs acting before, `delay` of them), for the
    free-run validation.
    """
    th = np.ascontiguousarray(theta, dtype=np.float64)
    uu = np.ascontiguousarray(u, dtype=np.float64)
    S, G, N = th.shape[0], uu.shape[0], uu.shape[1]
    x0a = np.asarray(x0, dtype=np.float64)
    start = np.empty((4, S, G))
    for i in range(4):
        start[i] = np.broadcast_to(x0a[i], (S, G))
    n_sub = max(1, int(np.ceil(dt / 1e-3 - 1e-9)))
    if feedback is None:
        kp, xd, delay, u_pre = 0.0, np.zeros(N), 0, np.zeros(0)
    else:
        kp, xd, delay, u_pre = feedback
    return _integrate(th, uu, start, float(const["A"]), float(const["Ps"]),
                      1.0 / float(const["v_s"]), float(const["u_max"]), dt / n_sub, n_sub,
                      feedback is not None, float(kp),
                      np.ascontiguousarray(xd, dtype=np.float64)[:N], int(delay),
                      np.ascontiguousarray(u_pre, dtype=np.float64))  # fmt: skip


@njit("UniTuple(f8, 2)(f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8)")
def _f(y: float, v: float, PL: float, sp: float, Kq: float, c: float, Ctl: float,
       inv_m: float, B: float, K: float, Fc: float, F0: float, A: float, Ps: float,
       inv_vs: float) -> tuple[float, float]:  # fmt: skip
    """x'' and P_L': the load flow through the spool opening sp (eq. (1)-(2)), the
    pressure build-up (eq. (3)) and the piston's motion with friction and load."""
    dp = Ps - PL if sp > 0.0 else Ps + PL
    QL = Kq * sp * math.sqrt(max(dp, 0.0))
    F = PL * A - K * y - B * v - Fc * math.tanh(v * inv_vs) - F0
    return F * inv_m, c * (QL - A * v - Ctl * PL)


@njit("UniTuple(f8[:, :, ::1], 2)(f8[:, ::1], f8[:, ::1], f8[:, :, ::1], f8, f8, f8, f8, "
      "f8, i8, b1, f8, f8[::1], i8, f8[::1])")
def _integrate(theta: np.ndarray, u: np.ndarray, start: np.ndarray, A: float, Ps: float,
               inv_vs: float, umax: float, h: float, n_sub: int, closed: bool, kp: float,
               xd: np.ndarray, delay: int, u_pre: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    S, G, N = theta.shape[0], u.shape[0], u.shape[1]
    X = np.empty((S, G, N))
    PLo = np.empty((S, G, N))
    sent = np.zeros(delay + 1)  # the closed loop's last delay + 1 commands, a ring
    h2, h6 = 0.5 * h, h / 6.0
    for si in range(S):
        Kq, c, Ctl, m, B, K, Fc, F0, tau = (theta[si, 0], theta[si, 1], theta[si, 2],
                                            theta[si, 3], theta[si, 4], theta[si, 5],
                                            theta[si, 6], theta[si, 7], theta[si, 8])
        ti = max(tau, 1e-12)
        e_half, e_full = math.exp(-h2 / ti), math.exp(-h / ti)
        e_first = (6.0 * ti / h) * -math.expm1(-h / (6.0 * ti))  # mean of exp(-t/tau), [0, h/6]
        inv_m = 1.0 / m
        for g in range(G):
            y, v, PL, s = start[0, si, g], start[1, si, g], start[2, si, g], start[3, si, g]
            for j in range(N):
                X[si, g, j] = y
                PLo[si, g, j] = PL
                if not closed:
                    uc = u[g, j]
                else:
                    sent[j % (delay + 1)] = min(max(kp * (xd[j] - y) + u[g, j], -umax), umax)
                    uc = sent[(j - delay) % (delay + 1)] if j >= delay else u_pre[j]
                for _ in range(n_sub):
                    s1 = uc + (s - uc) * e_first
                    s2 = uc + (s - uc) * e_half
                    s4 = uc + (s - uc) * e_full
                    # eq. (1)-(5): b* = x'', c* = P_L' at the four RK4 stages
                    b1, c1 = _f(y, v, PL, s1, Kq, c, Ctl, inv_m, B, K, Fc, F0, A, Ps, inv_vs)
                    a2 = v + h2 * b1
                    b2, c2 = _f(y + h2 * v, a2, PL + h2 * c1, s2, Kq, c, Ctl, inv_m, B, K, Fc,
                                F0, A, Ps, inv_vs)  # fmt: skip
                    a3 = v + h2 * b2
                    b3, c3 = _f(y + h2 * a2, a3, PL + h2 * c2, s2, Kq, c, Ctl, inv_m, B, K, Fc,
                                F0, A, Ps, inv_vs)  # fmt: skip
                    a4 = v + h * b3
                    b4, c4 = _f(y + h * a3, a4, PL + h * c3, s4, Kq, c, Ctl, inv_m, B, K, Fc,
                                F0, A, Ps, inv_vs)  # fmt: skip
                    y = y + h6 * (v + 2.0 * (a2 + a3) + a4)
                    v = v + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                    PL = min(max(PL + h6 * (c1 + 2.0 * (c2 + c3) + c4), -Ps), Ps)
                    s = s4
    return X, PLo

