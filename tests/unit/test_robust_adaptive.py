"""The robust-adaptive options of the NN laws (proposed.NetworkGains: leakage, w_max,
dead_zone, freeze_on_saturation) against the textbook equations (Ioannou & Sun, Robust
Adaptive Control, ch. 8), on hand-checked single steps; and the defaults reproduce the
paper's law bit for bit."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
from ehss_sim.study import RunCase, run_case

from ehss_rt.controllers import kernels, rbf
from ehss_rt.controllers.nn import NNBackstepping, NNGains
from ehss_rt.controllers.proposed import Proposed, ProposedGains
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import RefSample, State

P = HydraulicParams()
DT = 1e-3
# x1 = 3 mm, at rest, reference at 2 mm: e1 = 1 mm, a small command (no saturation)
S = State(0.003, 0.0, 0.0)
R = RefSample(0.002, 0.0)


def _nn(**opts: object) -> NNBackstepping:
    c = NNBackstepping(NNGains(**opts), P, DT)  # type: ignore[arg-type]
    c._reset(S, R, 0.0)
    return c


def _q1_phi1(g: NNGains, s: State = S, r: RefSample = R) -> tuple[float, np.ndarray]:
    """The NN law's network-1 update by hand, (49): q1 = dt gamma1 e1 / E1 (E1 = x1_scale),
    Phi1 = eq. (9) on the diagonal layout at xi1 = x1 / x1_scale."""
    e1 = s.x1 - r.xd
    q1 = DT * g.gamma1 * e1 / g.x1_scale
    return q1, np.array(rbf.phi_diagonal([s.x1 / g.x1_scale]))


W0 = np.linspace(-0.6, 0.8, 7)  # a non-zero W1_hat to leak from


def test_sigma_modification_is_the_papers_leak() -> None:
    """W1' = gamma1 (e1/E1 Phi1 - delta1 W1): Euler, W1 <- W1 (1 - dt gamma1 delta1) + q1 Phi1."""
    g = NNGains(delta1=0.5)
    c = _nn(delta1=0.5)
    c._W[:7] = W0
    c._step(S, R)
    q1, phi1 = _q1_phi1(g)
    want = W0 * (1.0 - DT * g.gamma1 * g.delta1) + q1 * phi1
    assert c.W1_hat == pytest.approx(want.tolist(), rel=1e-12, abs=1e-15)


def test_e_modification_leaks_in_proportion_to_the_error() -> None:
    """e-modification (Narendra & Annaswamy; Ioannou & Sun ch. 8):
    W1' = gamma1 (e1/E1 Phi1 - delta1 |e1/E1| W1), so per step
    W1 <- W1 (1 - delta1 |q1|) + q1 Phi1 with q1 = dt gamma1 e1 / E1."""
    g = NNGains(delta1=0.5, leakage="e")
    c = _nn(delta1=0.5, leakage="e")
    c._W[:7] = W0
    c._step(S, R)
    q1, phi1 = _q1_phi1(g)
    want = W0 * (1.0 - g.delta1 * abs(q1)) + q1 * phi1
    assert c.W1_hat == pytest.approx(want.tolist(), rel=1e-12, abs=1e-15)
    # hand numbers: e1 = 1 mm, E1 = 10 mm, gamma1 = 20: q1 = 1e-3 * 20 * 0.1 = 2e-3
    assert q1 == pytest.approx(2e-3)
    # no error, no leak (the sigma law would still leak)
    c2 = _nn(delta1=0.5, leakage="e")
    c2._W[:7] = W0
    c2._reset(S, RefSample(S.x1, 0.0), 0.0)
    c2._W[:7] = W0
    c2._step(S, RefSample(S.x1, 0.0))
    assert c2.W1_hat == pytest.approx(W0.tolist(), rel=1e-15)


def test_projection_onto_the_ball() -> None:
    """Euclidean projection: [3, 4] onto radius 1 is [0.6, 0.8]; inside, untouched."""
    W = np.array([3.0, 4.0, 0.1, 0.2])
    kernels.project_ball(W, 0, 2, 1.0)
    assert W.tolist() == pytest.approx([0.6, 0.8, 0.1, 0.2], rel=1e-15)
    kernels.project_ball(W, 2, 4, 1.0)  # ||[0.1, 0.2]|| < 1
    assert W.tolist() == pytest.approx([0.6, 0.8, 0.1, 0.2], rel=1e-15)


def test_projection_keeps_every_network_in_its_ball() -> None:
    c = _nn(w_max=0.5)
    c._W[:] = 2.0  # every network far outside
    c._step(S, R)
    for w in (c.W1_hat, c.W2_hat, c.W3_hat):
        assert math.fsum(x * x for x in w) == pytest.approx(0.25, rel=1e-12)
    # the projected step is the unprojected one scaled back: same direction
    ref = _nn()
    ref._W[:] = 2.0
    ref._step(S, R)
    w1 = np.array(ref.W1_hat)
    assert c.W1_hat == pytest.approx((0.5 * w1 / np.linalg.norm(w1)).tolist(), rel=1e-12)


def test_dead_zone_stops_adaptation_inside_only() -> None:
    inside = _nn(dead_zone=0.0015)  # |e1| = 1 mm <= 1.5 mm
    inside._W[:] = 0.3
    inside._step(S, R)
    assert inside._W.tolist() == [0.3] * 21  # no update, no leak
    outside = _nn(dead_zone=0.0005)  # |e1| = 1 mm > 0.5 mm: the ordinary law
    plain = _nn()
    outside._W[:] = plain._W[:] = 0.3
    assert outside._step(S, R) == plain._step(S, R)
    assert outside._W.tolist() == plain._W.tolist() != [0.3] * 21


@pytest.mark.parametrize("cls", [NNBackstepping, Proposed])
def test_freeze_on_saturation(cls: type) -> None:
    """A 50 mm error saturates the command: frozen weights with the option, moving
    weights without it."""
    far = RefSample(0.05, 0.0)
    G = ProposedGains if cls is Proposed else NNGains
    frozen = cls(G(freeze_on_saturation=True), P, DT)
    free = cls(G(), P, DT)
    for c in (frozen, free):
        c._reset(S, far, 0.0)
        c._W[:] = 0.1
        u = c._step(S, far)
        assert abs(u) > c.u_max
    assert frozen._W.tolist() == [0.1] * 21
    assert free._W.tolist() != [0.1] * 21
    # unsaturated, the option changes nothing
    a, b = cls(G(freeze_on_saturation=True), P, DT), cls(G(), P, DT)
    for c in (a, b):
        c._reset(S, R, 0.0)
    assert a._step(S, R) == b._step(S, R)
    assert a._W.tolist() == b._W.tolist()


def test_projection_bound_holds_in_closed_loop() -> None:
    case = RunCase("uncertain", "sim-multisine", "proposed", 2.0,
                   {"controller": {"proposed": {"w_max": 0.05}}})  # fmt: skip
    res = run_case(case)
    assert res.W_end <= 0.05 + 1e-12
    free = run_case(RunCase("uncertain", "sim-multisine", "proposed", 2.0))
    assert free.W_end > 0.05  # the bound was active: the test means something


# sha256 (first 16 hex) of u and y over 2-s runs of each law's defaults, recorded with the
# kernel as it was before these options existed (the paper's law): defaults reproduce it
GOLDEN = Path(__file__).with_name("golden_nn_laws.json")


@pytest.mark.parametrize("key", sorted(json.loads(GOLDEN.read_text())))
def test_defaults_reproduce_the_papers_law_bit_for_bit(key: str) -> None:
    sc, ref, ctrl = key.split("/")
    r = run_case(RunCase(sc, ref, ctrl, 2.0))
    h = hashlib.sha256(np.asarray(r.u).tobytes() + np.asarray(r.y).tobytes()).hexdigest()[:16]
    assert h == json.loads(GOLDEN.read_text())[key]


def test_compiled_runner_runs_the_options() -> None:
    """The compiled batch (ehss_sim.batch, which the studies and tune use) runs the same
    law as run_case with every option on: a stale numba cache of its loop (compiled
    against an older kernel, see ehss_rt.jit) would not."""
    from ehss_sim.batch import run_case_compiled

    opts = {"leakage": "e", "delta1": 2.0, "w_max": 0.3, "dead_zone": 2e-5,
            "freeze_on_saturation": True}  # fmt: skip
    case = RunCase("uncertain", "sim-square", "proposed", 2.0, {"controller": {"proposed": opts}})
    a, b = run_case(case), run_case_compiled(case)
    assert list(a.u) == pytest.approx(list(b.u), rel=1e-9, abs=1e-9)
