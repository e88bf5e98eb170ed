"""The model the fit simulates: eq. (1)-(5) with a spool lag, Coulomb friction and a
constant load, integrated as the simulated plant integrates it (classic RK4, h <= 1 ms,
zero-order hold on u), vectorised with numpy across many parameter sets and data
segments at once, so that one call gives the residuals for a whole finite-difference
Jacobian.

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

import numpy as np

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
    (or the excitation when `feedback` is given); x0: (4, G) start states (x, x', P_L, s)
    per segment; const: A, Ps, v_s, u_max. Returns (x, P_L), each (S, G, N): sample j is
    the state before u[:, j] is applied, as the rig measures it.

    feedback = (kp, xd, delay, u_pre): closed loop, the `sysid` law on the model's own
    position, c_j = clip(kp (xd_j - x_j) + u[:, j]), acting `delay` samples later (the
    rig's I/O dead time; u_pre: the inputs acting before, `delay` of them), for the
    free-run validation.
    """
    S, G, N = theta.shape[0], u.shape[0], u.shape[1]
    col = [theta[:, i : i + 1] for i in range(P)]  # (S, 1): broadcast over segments
    Kq, c, Ctl, m, B, K, Fc, F0, tau = col
    A, Ps, inv_vs, umax = const["A"], const["Ps"], 1.0 / const["v_s"], const["u_max"]
    n_sub = max(1, int(np.ceil(dt / 1e-3 - 1e-9)))
    h = dt / n_sub
    h2, h6 = 0.5 * h, h / 6.0
    ti = np.maximum(tau, 1e-12)
    e_half, e_full = np.exp(-h2 / ti), np.exp(-h / ti)
    e_first = (6.0 * ti / h) * -np.expm1(-h / (6.0 * ti))  # mean of exp(-t/tau) on [0, h/6]
    inv_m = 1.0 / m
    y = np.broadcast_to(x0[0], (S, G)).copy()
    v = np.broadcast_to(x0[1], (S, G)).copy()
    PL = np.broadcast_to(x0[2], (S, G)).copy()
    s = np.broadcast_to(x0[3], (S, G)).copy()
    X = np.empty((S, G, N))
    PLo = np.empty((S, G, N))

    def f(y: np.ndarray, v: np.ndarray, PL: np.ndarray, sp: np.ndarray):
        dp = np.where(sp > 0.0, Ps - PL, Ps + PL)
        QL = Kq * sp * np.sqrt(np.maximum(dp, 0.0))
        F = PL * A - K * y - B * v - Fc * np.tanh(v * inv_vs) - F0
        return F * inv_m, c * (QL - A * v - Ctl * PL)

    sent: list[np.ndarray] = []
    for j in range(N):
        X[:, :, j] = y
        PLo[:, :, j] = PL
        if feedback is None:
            uc = u[:, j]
        else:
            kp, xd, delay, u_pre = feedback
            sent.append(np.clip(kp * (xd[j] - y) + u[:, j], -umax, umax))
            uc = sent[j - delay] if j >= delay else np.full((S, G), u_pre[j])
        for _ in range(n_sub):
            s1 = uc + (s - uc) * e_first
            s2 = uc + (s - uc) * e_half
            s4 = uc + (s - uc) * e_full
            b1, c1 = f(y, v, PL, s1)
            a2 = v + h2 * b1
            b2, c2 = f(y + h2 * v, a2, PL + h2 * c1, s2)
            a3 = v + h2 * b2
            b3, c3 = f(y + h2 * a2, a3, PL + h2 * c2, s2)
            a4 = v + h * b3
            b4, c4 = f(y + h * a3, a4, PL + h * c3, s4)
            y = y + h6 * (v + 2.0 * (a2 + a3) + a4)
            v = v + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            PL = np.clip(PL + h6 * (c1 + 2.0 * (c2 + c3) + c4), -Ps, Ps)
            s = s4
    return X, PLo
