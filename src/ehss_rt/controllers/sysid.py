"""`sysid`: the identification experiment as a control law (ehss_rt.controllers.excitation).

    u = kp (x1d - x1) + r(t) e(t)

A low-gain position loop around the hold reference x1d (the cylinder integrates: without
it the axis would drift to an end stop) plus the designed excitation. The service runs it
like any law, so the supervisor's stroke, velocity, |u| and slew limits and every trip
stay in force. Time is the law's own step count since `reset` (the service resets it at
activation), so t = k dt; the excitation is precomputed once per multisine period.
"""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import BaseModel

from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.common import merge_gains
from ehss_rt.controllers.excitation import SysidGains, excitation
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import RefSample, State


class Sysid(Controller):
    """Centring P loop + ramped multisine on the valve command (module docstring)."""

    name: ClassVar[str] = "sysid"
    Gains: ClassVar[type[BaseModel]] = SysidGains
    gains: SysidGains

    def __init__(
        self, gains: SysidGains, nominal: HydraulicParams, dt: float, u_max: float = 10.0
    ) -> None:
        super().__init__(dt, u_max)
        self.nominal = nominal  # unused by the law; kept for a uniform constructor
        self._apply(SysidGains.model_validate(gains))
        self.k = 0

    def _apply(self, g: SysidGains) -> None:
        self.gains = g
        self.kp = g.kp
        self.n_total = round(g.duration_s / self.dt)
        # the whole ramped excitation as a table: one list index per period
        self._table = excitation(g, self.dt, self.n_total).tolist()

    def set_gains(self, gains: BaseModel | dict[str, Any]) -> None:
        """A new design: the excitation table is rebuilt (takes effect at once)."""
        self._apply(merge_gains(self.gains, gains))

    @property
    def done(self) -> bool:
        """The excitation has ended (the P loop alone holds the axis)."""
        return self.k >= self.n_total

    def _reset(self, s: State, r: RefSample, u0: float) -> None:
        self.k = 0

    def _step(self, s: State, r: RefSample) -> float:
        k = self.k
        self.k = k + 1
        exc = self._table[k] if k < self.n_total else 0.0
        return self.kp * (r.xd - s.x1) + exc
