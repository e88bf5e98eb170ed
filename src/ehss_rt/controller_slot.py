"""The controller slot: the running control law, the one fading out after a switch, the
gains set for laws not running, and the bumpless switch.

Bumpless switch: the new law is reset in the period it first runs, on THAT period's
state and reference and the command applied (so its initial conditions x2c(0) = x2d(0),
x_hat(0) = x, ... hold at its first step); the previous law keeps running for a while
and the command fades from its output to the new one's,

    u = w u_old + (1 - w) u_new,  w = exp(-t / bumpless_tau_s).

A new law's own first periods are not smooth (its DSC filters start from x2c(0) = x2d(0),
x3c(0) = x3d(0) with zero derivative and reach the moving x2d', x3d' only after a few
alpha; /alpha3 makes that a volts-large step at its second period), so a fixed offset
taken at its first period cannot hide it; a fade can.

Builds (`build`, `merged_gains`) run on the caller's thread; `select`, `store_gains`,
`activate` and `step` on the loop thread.
"""

from __future__ import annotations

import math
import time

from pydantic import BaseModel, ValidationError

from ehss_rt.config import Config, ConfigError
from ehss_rt.controllers import gains_model, make_controller
from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.bounds import out_of_bounds
from ehss_rt.errors import ServiceError, first_error
from ehss_rt.loop import Histogram
from ehss_rt.signals import RefSample, State
from ehss_rt.telemetry import CONTROLLER_INDEX

FADE_END = 1e-4  # the old law is dropped once its weight w is below this


class ControllerSlot:
    """The running law and the bumpless switch (module docstring)."""

    def __init__(self, config: Config, dt: float, name: str | None = None) -> None:
        """The law `name` (default: config's controller.name) runs first."""
        self.config = config
        self.dt = dt
        if name is None:
            name = config.controller.name
        try:
            ctrl = make_controller(name, config, dt)
        except (ValueError, ValidationError) as exc:
            raise ConfigError(f"controller.name: {exc}") from None
        self.ctrl: Controller = ctrl
        self.name = name
        self.index = CONTROLLER_INDEX.get(name, -1)  # telemetry's controller column
        self.gains: dict[str, BaseModel] = {}  # set_gains for laws not running
        self.old: Controller | None = None  # the law fading out
        self.fade = 0.0  # w, the old law's weight
        self.arm = False  # reset the running law in the period it first steps
        tau = config.supervisor.bumpless_tau_s
        self.decay = math.exp(-dt / tau) if tau > 0.0 else 0.0
        # when set (a bench), each period's call of the running law's step is timed into
        # it [us]: the kernel as the period makes it, apart from the rest of the period
        self.step_us: Histogram | None = None

    # --- caller's thread ---------------------------------------------------------------
    def build(self, name: object) -> tuple[str, Controller]:
        """select_controller: a new law, with the gains set for it earlier."""
        if not isinstance(name, str):
            raise ServiceError("bad_args", "select_controller: 'name' (str) is required")
        try:
            ctrl = make_controller(name, self.config, self.dt)
        except (ValueError, ValidationError) as exc:
            raise ServiceError("unknown_controller", str(exc)) from None
        if name in self.gains:
            ctrl.set_gains(self.gains[name])
        return name, ctrl

    def merged_gains(self, name: object, gains: object) -> tuple[str, BaseModel]:
        """set_gains: the law's gains (set earlier, else the running ones, else its
        defaults) with `gains` laid over them, checked against the law's bounds."""
        if not isinstance(name, str) or not isinstance(gains, dict):
            raise ServiceError(
                "bad_args", "set_gains: 'controller' (str) and 'gains' (mapping) required"
            )
        try:
            model = gains_model(name)
        except ValueError as exc:
            raise ServiceError("unknown_controller", str(exc)) from None
        base = self.gains.get(name)
        if base is None and name == self.name:
            base = self.ctrl.gains
        try:
            merged = model.model_validate({**(base.model_dump() if base else {}), **gains})
        except ValidationError as exc:
            key, msg = first_error(exc)
            raise ServiceError("bad_gains", f"{name}.{key}: {msg}") from None
        why = out_of_bounds(name, gains) if self.config.controller.measured_gain_bounds else ""
        if why:
            raise ServiceError("bad_gains", f"{name}.{why}")
        return name, merged

    # --- loop thread -------------------------------------------------------------------
    def select(self, name: str, ctrl: Controller, active: bool) -> None:
        """Switch to `ctrl`; while active the switch is bumpless (module docstring)."""
        self.old = self.ctrl if active and self.decay > 0.0 else None
        self.ctrl, self.name = ctrl, name
        self.index = CONTROLLER_INDEX.get(name, -1)
        self.arm = active

    def store_gains(self, name: str, gains: BaseModel) -> bool:
        """Keep `gains` for `name`; apply them now if it is the running law."""
        self.gains[name] = gains
        if name == self.name:
            self.ctrl.set_gains(gains)
            return True
        return False

    def activate(self, s: State, r: RefSample) -> None:
        """Start the running law from (s, r) with the valve at null."""
        self.ctrl.reset(s, r, 0.0)
        self.old, self.arm = None, False

    def drop_old(self) -> None:
        self.old = None

    def step(self, s: State, r: RefSample, u_applied: float) -> float:
        """One period of the running law (and the fade from the old one); `u_applied`:
        the command applied last period, the reset's starting point after a switch."""
        ctrl = self.ctrl
        if self.arm:  # first period of a newly selected law
            self.arm = False
            ctrl.reset(s, r, u_applied)
            self.fade = 1.0 if self.old is not None else 0.0
        h = self.step_us
        if h is None:
            u = ctrl.step(s, r)
        else:
            t0 = time.perf_counter()
            u = ctrl.step(s, r)
            h.add((time.perf_counter() - t0) * 1e6)
        old = self.old
        if old is not None:
            uo = old.step(s, r)
            if old.nonfinite or uo - uo != 0.0:
                self.old = None  # the old law failed: hand over at once
            else:
                w = self.fade
                u += w * (uo - u)
                w *= self.decay
                self.fade = w
                if w < FADE_END:
                    self.old = None
        return u


__all__ = ["ControllerSlot"]
