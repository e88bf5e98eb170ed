"""The one interface every controller implements: state in, valve command out.

Pure math: no clock, no I/O, no logging. The period dt is fixed at construction. A
controller never returns NaN or inf: `step` wraps the subclass's `_step`, saturates to
|u| <= u_max, and when anything is non-finite it returns 0.0 and sets `nonfinite`, which
the supervisor turns into a latched fault.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

from pydantic import BaseModel

from ehss_rt.signals import RefSample, State


class Controller(ABC):
    """Base class. Subclasses set `name`, `Gains`, `gains` and implement `_step`, `_reset`
    and `set_gains`."""

    name: ClassVar[str] = "abstract"
    Gains: ClassVar[type[BaseModel]]
    gains: BaseModel  # the gains in use, an instance of `Gains` (set by the subclass)

    def __init__(self, dt: float, u_max: float = 10.0) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.dt = dt
        self.u_max = u_max
        self.nonfinite = False
        self.gains_source = "given"  # make_controller says where the gains came from

    @abstractmethod
    def _step(self, s: State, r: RefSample) -> float:
        """One period of the control law; may return any float."""

    @abstractmethod
    def _reset(self, s: State, r: RefSample, u0: float) -> None:
        """Start from the current state with command u0 applied (bumpless switch)."""

    @abstractmethod
    def set_gains(self, gains: BaseModel | dict[str, Any]) -> None:
        """New gains (a full `Gains` model or a partial dict), bounded by `Gains` (a
        pydantic ValidationError names the key), applied without a bump in u."""

    def adaptive_peak(self) -> float:
        """The largest |adaptive state| (an RBF law's weights W_hat), inf when one is
        non-finite; 0.0 for a law without any. The supervisor's divergence check
        (`weight_max`) reads it every period while active."""
        return 0.0

    def reset(self, s: State, r: RefSample, u0: float = 0.0) -> None:
        self.nonfinite = False
        self._reset(s, r, u0)

    def step(self, s: State, r: RefSample) -> float:
        u = self._step(s, r)
        if not math.isfinite(u):
            self.nonfinite = True
            return 0.0
        um = self.u_max
        return um if u > um else (-um if u < -um else u)
