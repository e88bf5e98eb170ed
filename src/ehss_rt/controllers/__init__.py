"""Controllers registry and [controller] config (owner: controllers work)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ControllerConfig(BaseModel):
    """STUB: owner fills in the fields."""

    model_config = ConfigDict(extra="forbid")
