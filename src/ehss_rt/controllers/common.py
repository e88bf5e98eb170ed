"""Small helpers shared by the controllers (no control law here)."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel

G = TypeVar("G", bound=BaseModel)


def merge_gains(current: G, update: BaseModel | dict[str, Any]) -> G:
    """Validate `update` (a model of current's class, or a partial dict) against the
    bounds of current's class, keeping current's values for keys not given. Raises
    pydantic.ValidationError naming the offending key."""
    cls = type(current)
    if isinstance(update, BaseModel):
        update = update.model_dump()
    return cls.model_validate({**current.model_dump(), **dict(update)})


def check_filter_constant(name: str, alpha: float, dt: float) -> None:
    """Explicit Euler of alpha x' + x = u is stable only for dt < 2 alpha. The Gains
    models already demand alpha > 0.5 ms (enough for any dt <= 1 ms, so a request that
    validates never fails here at 1 kHz); this catches a slower loop."""
    if not alpha * 2.0 > dt:
        raise ValueError(f"{name} = {alpha} s must exceed dt/2 = {dt / 2} s (Euler stability)")
