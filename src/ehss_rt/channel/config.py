"""Channel settings (owner: host-link work)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ChannelConfig(BaseModel):
    """STUB: owner fills in the fields."""

    model_config = ConfigDict(extra="forbid")
