"""Lifecycle, limits, watchdogs, latched faults (owner: service work)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class SupervisorConfig(BaseModel):
    """STUB: owner fills in the fields."""

    model_config = ConfigDict(extra="forbid")
