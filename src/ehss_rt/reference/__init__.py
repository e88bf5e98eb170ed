"""References registry and [reference] config (owner: plant/study work)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ReferenceConfig(BaseModel):
    """STUB: owner fills in the fields."""

    model_config = ConfigDict(extra="forbid")
