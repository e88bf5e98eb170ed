"""The per-period maths of the RBF backstepping laws, eq. (11)-(40) and (49), written
once as a function on flat float64 arrays: compiled by numba where it is installed
(ehss_rt.jit), plain Python otherwise, identical to rounding (tests/unit/test_kernels.py).

`proposed.RBFBackstepping` (the 1 kHz service's controller object) calls it every
period, and so does every offline run (simulate, compare, tune, robustness) through
the same object: one implementation of each law.

Arrays (owned by the controller object, allocated once; the kernel writes `s`, `W` and
`P` in place and allocates nothing):
- ``c``: constants, laid out by the C_* indices below (gains folded with dt, scales,
  nominal-model coefficients), rebuilt by `set_gains`;
- ``s``: x2c, x3c, z1, z2, z3, x1_hat, x2_hat, x3_hat, and at S_PEAK max |W_hat| after
  the last committed step (inf if one is non-finite: the supervisor's divergence check
  reads it, no pass over W of its own);
- ``W``: W1_hat, W2_hat, W3_hat end to end (rbf.Layout.offsets: 7 + 7 + 7 weights on
  the diagonal layout, 5 + 25 + 125 on the lattice; c[C_LAYOUT] says which);
- ``P``: scratch of N_SCRATCH values: Phi1 | Phi2 | Phi3, then the lattice's 1-D
  Gaussians.

A non-finite command or adaptation signal commits nothing (returns NaN, `s` and `W`
untouched), so one bad sample cannot poison the weights.
"""

from __future__ import annotations

import math

import numpy as np

from ehss_rt.controllers.rbf import (
    CENTRES,
    DIAGONAL_CENTRES,
    N_C,
    N_DIAG,
    N_WEIGHTS,
    OFFSETS,
    SIGMA,
)  # fmt: skip
from ehss_rt.jit import njit

# constant-vector layout (see RBFBackstepping._apply for the values)
(C_COMP, C_K1, C_K2, C_K3, C_IA2, C_IA3, C_IX1, C_IV, C_IF, C_S1, C_S2, C_S3,
 C_RT1, C_RT2, C_RT3, C_L1, C_L2, C_L3, C_A21, C_A22, C_C2, C_A32, C_A33, C_PS, C_IA,
 C_DPMIN, C_KG3, C_DT, C_B1, C_B2, C_B3, C_GZ1, C_GZ2, C_GZ3, C_SATC, C_UMAX,
 C_LAYOUT, C_A2F, C_IVS, C_WM1, C_WM2, C_WM3, C_EM1, C_EM2, C_EM3, C_DZ, C_FRZ,
 N_CONST) = range(48)  # fmt: skip
# C_WM*..C_FRZ: the robust-adaptive options (gains.NetworkGains; all 0 = off, the
# paper's law): projection radius of each W_i, e-modification gain of each W_i (the
# sigma leak C_L* is then 1), dead zone on |e1| [m], adaptation frozen under saturation.
N_STATE = 9
S_PEAK = 8  # max |W_hat| (s[S_PEAK])
_CENTRES = np.array(CENTRES)
_Q = 1.0 / (2.0 * SIGMA * SIGMA)
_O2, _O3 = OFFSETS[1], OFFSETS[2]
_DCENTRES = np.array(DIAGONAL_CENTRES)
_D2, _D3, _DW = N_DIAG, 2 * N_DIAG, 3 * N_DIAG  # diagonal layout: offsets, weights
# 1 / (2 sigma_n^2), sigma_n = 0.5 sqrt(n) (rbf.phi_diagonal)
_QD1, _QD2, _QD3 = 1.0 / 0.5, 1.0 / 1.0, 1.0 / 1.5
_G1, _G2, _G3 = N_WEIGHTS, N_WEIGHTS + N_C, N_WEIGHTS + 2 * N_C  # lattice: 1-D Gaussians in P
N_SCRATCH = N_WEIGHTS + 3 * N_C  # P's length, enough for either layout


@njit("UniTuple(float64, 3)(float64, float64, float64, float64[::1], float64[::1])")
def lattice_phi(
    xi1: float, xi2: float, xi3: float, W: np.ndarray, P: np.ndarray
) -> tuple[float, float, float]:
    """eq. (9) on the lattice, normalised (rbf.phi_lattice): P <- Phi1 | Phi2 | Phi3
    (155 values), returns (W1^T Phi1, W2^T Phi2, W3^T Phi3). 1-D Gaussians per input
    (kept in P after the node values), node values products."""
    for j in range(N_C):
        cj = _CENTRES[j]
        P[_G1 + j] = math.exp(-_Q * (xi1 - cj) * (xi1 - cj))
        P[_G2 + j] = math.exp(-_Q * (xi2 - cj) * (xi2 - cj))
        P[_G3 + j] = math.exp(-_Q * (xi3 - cj) * (xi3 - cj))
    # partition of unity (rbf.phi_lattice): the node sum factorises over the inputs, so
    # normalising each input's Gaussians normalises every network's node values
    n1 = 1.0 / (P[_G1] + P[_G1 + 1] + P[_G1 + 2] + P[_G1 + 3] + P[_G1 + 4])
    n2 = 1.0 / (P[_G2] + P[_G2 + 1] + P[_G2 + 2] + P[_G2 + 3] + P[_G2 + 4])
    n3 = 1.0 / (P[_G3] + P[_G3 + 1] + P[_G3 + 2] + P[_G3 + 3] + P[_G3 + 4])
    for j in range(N_C):
        P[_G1 + j] *= n1
        P[_G2 + j] *= n2
        P[_G3 + j] *= n3
    acc1 = 0.0
    acc2 = 0.0
    acc3 = 0.0
    for i in range(N_C):
        p = P[_G1 + i]
        P[i] = p
        acc1 += W[i] * p
        for j in range(N_C):
            pij = p * P[_G2 + j]
            m = _O2 + i * N_C + j
            P[m] = pij
            acc2 += W[m] * pij
            base = _O3 + (i * N_C + j) * N_C
            for k in range(N_C):
                pijk = pij * P[_G3 + k]
                P[base + k] = pijk
                acc3 += W[base + k] * pijk
    return acc1, acc2, acc3


@njit("UniTuple(float64, 3)(float64, float64, float64, float64[::1], float64[::1])")
def diagonal_phi(
    xi1: float, xi2: float, xi3: float, W: np.ndarray, P: np.ndarray
) -> tuple[float, float, float]:
    """eq. (9) on the diagonal layout (rbf.py): P <- Phi1 | Phi2 | Phi3 (7 values
    each), returns (W1^T Phi1, W2^T Phi2, W3^T Phi3)."""
    acc1 = 0.0
    acc2 = 0.0
    acc3 = 0.0
    for j in range(N_DIAG):
        cj = _DCENTRES[j]
        d1 = (xi1 - cj) * (xi1 - cj)
        d2 = d1 + (xi2 - cj) * (xi2 - cj)
        d3 = d2 + (xi3 - cj) * (xi3 - cj)
        p1 = math.exp(-_QD1 * d1)
        p2 = math.exp(-_QD2 * d2)
        p3 = math.exp(-_QD3 * d3)
        P[j] = p1
        P[_D2 + j] = p2
        P[_D3 + j] = p3
        acc1 += W[j] * p1
        acc2 += W[_D2 + j] * p2
        acc3 += W[_D3 + j] * p3
    return acc1, acc2, acc3


@njit("float64(float64[::1], int64)")
def max_abs(W: np.ndarray, n: int) -> float:
    """max |W[:n]|, inf if one is non-finite."""
    peak = 0.0
    for m in range(n):
        aw = abs(W[m])
        if not aw <= peak:
            peak = aw if aw == aw else math.inf
    return peak


@njit("float64(float64[::1], float64[::1], int64, int64, float64, float64, float64)")
def adapt_weights(W: np.ndarray, P: np.ndarray, lo: int, hi: int, leak: float, q: float,
                  peak: float) -> float:
    """W[lo:hi] <- W leak + q Phi (explicit Euler of (20)(30)(40)); returns max(peak,
    max |W[lo:hi]|), inf if one is non-finite."""
    for m in range(lo, hi):
        w = W[m] * leak + q * P[m]
        W[m] = w
        aw = abs(w)
        if not aw <= peak:
            peak = aw if aw == aw else math.inf
    return peak


@njit("void(float64[::1], int64, int64, float64)")
def project_ball(W: np.ndarray, lo: int, hi: int, radius: float) -> None:
    """W[lo:hi] <- its Euclidean projection onto the ball ||w|| <= radius (the
    discrete-time parameter projection of Ioannou & Sun, Robust Adaptive Control, ch. 8):
    scaled back onto the sphere when the step left the ball, untouched inside."""
    n2 = 0.0
    for m in range(lo, hi):
        n2 += W[m] * W[m]
    if n2 > radius * radius:
        f = radius / math.sqrt(n2)
        for m in range(lo, hi):
            W[m] *= f


@njit("float64(float64[::1], float64[::1], float64[::1], float64[::1], float64, float64, "
      "float64, float64, float64)")  # fmt: skip
def rbf_backstepping_step(
    c: np.ndarray, s: np.ndarray, W: np.ndarray, P: np.ndarray,
    x1: float, x2: float, x3: float, xd: float, xd1: float,
) -> float:  # fmt: skip
    """One period of eq. (12)-(40) (compensated, c[C_COMP] = 1) or (49) (c[C_COMP] = 0).
    Returns the unsaturated command u [V] (NaN: nothing committed); s[S_PEAK] is then
    max |W_hat| (module docstring)."""
    # RBF networks (8)-(9) on normalised inputs, on the configured layout
    xi1 = x1 * c[C_IX1]
    xi2 = x2 * c[C_IV]
    xi3 = x3 * c[C_IF]
    if c[C_LAYOUT] == 0.0:
        o2, o3, nw = _D2, _D3, _DW
        acc1, acc2, acc3 = diagonal_phi(xi1, xi2, xi3, W, P)  # P: Phi1 | Phi2 | Phi3
    else:
        o2, o3, nw = _O2, _O3, N_WEIGHTS
        acc1, acc2, acc3 = lattice_phi(xi1, xi2, xi3, W, P)
    d1_hat = c[C_S1] * acc1
    d2_hat = c[C_S2] * acc2
    d3_hat = c[C_S3] * acc3

    x2c = s[0]
    x3c = s[1]
    k1 = c[C_K1]
    k2 = c[C_K2]
    k3 = c[C_K3]
    c2 = c[C_C2]
    # step 1
    e1 = x1 - xd  # (12)
    x2d = -d1_hat - k1 * e1 + xd1  # (13), sign fixed
    x2c_dot = (x2d - x2c) * c[C_IA2]  # (14)
    # step 2
    e2 = x2 - x2c  # (22)
    f2 = -c[C_A21] * x1 - c[C_A22] * x2 - c[C_A2F] * math.tanh(x2 * c[C_IVS])  # (7), (4)'s Fc
    x3d = (-d2_hat - k2 * e2 - e1 + x2c_dot - f2) / c2  # (23), g1 = 1
    x3c_dot = (x3d - x3c) * c[C_IA3]  # (24)
    # step 3
    e3 = x3 - x3c  # (32)
    f3 = -c[C_A32] * x2 - c[C_A33] * x3  # (7), nominal
    num = -d3_hat - k3 * e3 - c2 * e2 + x3c_dot - f3
    # g3 > 0 for either sign of u, so sign(u) = sign(num); drop floored at dp_min
    dp = c[C_PS] - x3 * c[C_IA] if num > 0.0 else c[C_PS] + x3 * c[C_IA]
    if not dp > c[C_DPMIN]:
        dp = c[C_DPMIN]
    g3 = c[C_KG3] * math.sqrt(dp)
    u = num / g3  # (49) when not compensated

    comp = c[C_COMP] != 0.0
    z1 = s[2]
    z2 = s[3]
    z3 = s[4]
    zb1 = x1 - s[5]  # (18)(28)(38)
    zb2 = x2 - s[6]
    zb3 = x3 - s[7]
    if comp:  # compensated errors (17)(27)(37) plus prediction errors -> (20)(30)(40)
        q1 = (e1 - z1 + c[C_GZ1] * zb1) * c[C_RT1]
        q2 = (e2 - z2 + c[C_GZ2] * zb2) * c[C_RT2]
        q3 = (e3 - z3 + c[C_GZ3] * zb3) * c[C_RT3]
    else:  # (49): the classic tuning law on e_i (v_i = e_i, no zb_i)
        q1 = e1 * c[C_RT1]
        q2 = e2 * c[C_RT2]
        q3 = e3 * c[C_RT3]
    if not math.isfinite(u + q1 + q2 + q3 + acc1 + acc2 + acc3):
        return math.nan  # commit nothing

    um = c[C_UMAX]
    # robust options: no adaptation inside the dead zone or, if asked, while saturated
    adapt = not (c[C_DZ] > 0.0 and abs(e1) <= c[C_DZ])
    if c[C_FRZ] != 0.0 and (u > um or u < -um):
        adapt = False
    if adapt:
        # adaptive laws (20)(30)(40), explicit Euler: W <- W (1 - dt gamma delta) + q Phi,
        # and max |W_hat| on the way (a NaN or inf weight makes it inf)
        l1 = c[C_L1]
        l2 = c[C_L2]
        l3 = c[C_L3]
        if c[C_EM1] + c[C_EM2] + c[C_EM3] > 0.0:  # e-modification: leak delta |q_i|
            l1 = 1.0 - c[C_EM1] * abs(q1)
            l2 = 1.0 - c[C_EM2] * abs(q2)
            l3 = 1.0 - c[C_EM3] * abs(q3)
        peak = adapt_weights(W, P, 0, o2, l1, q1, 0.0)
        peak = adapt_weights(W, P, o2, o3, l2, q2, peak)
        peak = adapt_weights(W, P, o3, nw, l3, q3, peak)
        if c[C_WM1] > 0.0:  # projection onto ||W_i|| <= M_i, after the step
            project_ball(W, 0, o2, c[C_WM1])
            project_ball(W, o2, o3, c[C_WM2])
            project_ball(W, o3, nw, c[C_WM3])
            peak = max_abs(W, nw)  # the projection shrank them
        s[S_PEAK] = peak  # W unchanged when not adapting: the last peak stands

    dt = c[C_DT]
    s[0] = x2c + dt * x2c_dot  # (14)
    s[1] = x3c + dt * x3c_dot  # (24)
    if not comp:  # (49): only the filters; z_i, x_i_hat stay 0, unstepped
        return u
    u_sat = um if u > um else (-um if u < -um else u)  # the command actually applied
    s[2] = z1 + dt * (-k1 * z1 + z2 + (x2c - x2d))  # (16)
    s[3] = z2 + dt * (-k2 * z2 - z1 + c2 * z3 + c2 * (x3c - x3d))  # (26)
    s[4] = z3 + dt * (-k3 * z3 - c2 * z2 + c[C_SATC] * g3 * (u_sat - u))  # (36)
    s[5] = s[5] + dt * (d1_hat + x2 + c[C_B1] * zb1)  # (19)
    s[6] = s[6] + dt * (d2_hat + c2 * x3 + f2 + c[C_B2] * zb2)  # (29)
    s[7] = s[7] + dt * (d3_hat + g3 * u_sat + f3 + c[C_B3] * zb3)  # (39)
    return u



# --- PID (47) and DSC backstepping (48): the same treatment, scalar state -------------
(P_KP, P_KI, P_KD, P_TF, P_ITFDT, P_DT, P_UMAX, N_PID) = range(8)


@njit("UniTuple(float64, 4)(float64[::1], float64, float64, float64, float64, float64)")
def pid_step(
    c: np.ndarray, I: float, D: float, e_prev: float, x1: float, xd: float  # noqa: E741
) -> tuple[float, float, float, float]:
    """eq. (47), see pid.py: returns (u, I, D, e_prev), the state unchanged when u is
    not finite."""
    e = xd - x1
    Dn = (c[P_TF] * D + e - e_prev) * c[P_ITFDT]
    I_new = I + e * c[P_DT]
    pd = c[P_KP] * e + c[P_KD] * Dn
    u = pd + c[P_KI] * I_new
    um = c[P_UMAX]
    if (u > um or u < -um) and e * u > 0.0:
        # anti-windup (conditional integration): keep the old integral
        I_new = I
        u = pd + c[P_KI] * I_new
    if u - u == 0.0:  # finite: commit; a NaN/inf sample leaves the state untouched
        return u, I_new, Dn, e
    return u, I, D, e_prev


(D_K1, D_K2, D_K3, D_IA2, D_IA3, D_A21, D_A22, D_C2, D_A32, D_A33, D_PS, D_IA, D_DPMIN,
 D_KG3, D_DT, D_A2F, D_IVS, N_DSC) = range(18)  # fmt: skip


@njit("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64, "
      "float64, float64)")  # fmt: skip
def dsc_step(
    c: np.ndarray, x2c: float, x3c: float,
    x1: float, x2: float, x3: float, xd: float, xd1: float,
) -> tuple[float, float, float]:  # fmt: skip
    """eq. (48), see dsc.py: returns (u, x2c, x3c), filters unchanged when u is not
    finite."""
    c2 = c[D_C2]
    e1 = x1 - xd  # (12)
    x2d = -c[D_K1] * e1 + xd1  # (13), no NN term
    x2c_dot = (x2d - x2c) * c[D_IA2]  # (14)
    e2 = x2 - x2c  # (22)
    f2 = -c[D_A21] * x1 - c[D_A22] * x2 - c[D_A2F] * math.tanh(x2 * c[D_IVS])  # (7), (4)'s Fc
    x3d = (-c[D_K2] * e2 - e1 + x2c_dot - f2) / c2  # (23), g1 = 1
    x3c_dot = (x3d - x3c) * c[D_IA3]  # (24)
    e3 = x3 - x3c  # (32)
    f3 = -c[D_A32] * x2 - c[D_A33] * x3  # (7), nominal
    num = -c[D_K3] * e3 - c2 * e2 + x3c_dot - f3
    # g3 > 0 for either sign, so sign(u) = sign(num); pressure drop floored at dp_min
    dp = c[D_PS] - x3 * c[D_IA] if num > 0.0 else c[D_PS] + x3 * c[D_IA]
    if not dp > c[D_DPMIN]:
        dp = c[D_DPMIN]
    u = num / (c[D_KG3] * math.sqrt(dp))  # (48)
    if u - u == 0.0:  # finite: commit the Euler steps of (14), (24)
        dt = c[D_DT]
        return u, x2c + dt * x2c_dot, x3c + dt * x3c_dot
    return u, x2c, x3c
