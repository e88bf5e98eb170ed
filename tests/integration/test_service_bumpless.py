"""Bumpless switch while tracking: in the first 20 periods after select_controller the
command changes per period no more than tracking itself made it change just before, plus
a small bound (the new law starts from this period's state; the command fades from the
old law's output to the new one's with bumpless_tau_s)."""

from __future__ import annotations

import itertools

import pytest
from service_doubles import make_service, samples

from ehss_rt.telemetry import ACTIVE, CONTROLLER_INDEX

N = 20  # periods compared on each side of the switch
BOUND_V = 0.1  # [V] per period beyond the pre-switch rate of change


def _switch(a: str, b: str) -> tuple[list[float], int]:
    svc = make_service(controller={"name": a})
    try:
        svc.call("load_trajectory", {"spec": {"name": "exp-sine"}})
        svc.call("activate")
        svc.call("start")
        assert svc.wait_periods(700)  # well into tracking
        k0 = svc.telemetry.head
        svc.call("select_controller", {"name": b})
        cols = samples(svc, k0 - N - 2, k0 + 3 * N)
    finally:
        svc.stop()
    assert all(s == ACTIVE for s in cols["state"])
    ks = cols["controller"].index(CONTROLLER_INDEX[b])  # first period of the new law
    assert ks > N
    return cols["u"], ks


@pytest.mark.parametrize(("a", "b"), [("pid", "proposed"), ("proposed", "pid"),
                                      ("dsc", "proposed")])
def test_switch_while_tracking_is_bumpless(a: str, b: str) -> None:
    u, ks = _switch(a, b)
    du = [abs(y - x) for x, y in itertools.pairwise(u)]
    before = max(du[ks - N - 1 : ks - 1])  # tracking alone: the old law's own changes
    after = max(du[ks - 1 : ks - 1 + N])  # the switch period and the 19 after it
    assert after <= before + BOUND_V, (a, b, before, after, u[ks - 2 : ks + 5])
    assert max(abs(v) for v in u[ks : ks + N]) < 10.0  # nowhere near saturation
