"""Fault injection for the CAN rig emulator: what a bad rig does to its frames.

Configured in ``[rig.options.emulator.faults]`` or on the ``ehss-rt rig-emulator`` command
line. Times are seconds since the emulator started.
"""

from __future__ import annotations

import random
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

SensorName = Literal["position", "p1", "p2", "force"]


class EmulatorFaults(BaseModel):
    model_config = ConfigDict(extra="forbid")

    drop_fraction: float = Field(0.0, ge=0.0, le=1.0, description="drop this fraction of frames")
    delay_s: float = Field(0.0, ge=0.0, le=10.0, description="send sensor frames this late [s]")
    freeze: list[SensorName] = Field(
        default_factory=list, description="sensor values frozen at their value at faults_after_s"
    )
    faults_after_s: float = Field(
        0.0, ge=0.0, description="drop/delay/freeze start this long after start [s]"
    )
    stop_heartbeat_after_s: float | None = Field(
        None, ge=0.0, description="stop sending heartbeats after this long [s]"
    )
    die_after_s: float | None = Field(
        None, ge=0.0, description="exit at once (no goodbye frames) after this long [s]"
    )
    seed: int = Field(0, ge=0, description="seed of the drop decisions")
    stuck_u: float | None = Field(
        None, ge=-10.0, le=10.0,
        description="valve spool stuck at this input [V] from faults_after_s (runaway)",
    )

    @property
    def any(self) -> bool:
        return bool(
            self.drop_fraction
            or self.delay_s
            or self.freeze
            or self.stop_heartbeat_after_s is not None
            or self.die_after_s is not None
            or self.stuck_u is not None
        )


class FaultInjector:
    """Decides, frame by frame, what the configured faults do. No clock of its own: the
    emulator passes its elapsed time."""

    def __init__(self, faults: EmulatorFaults) -> None:
        self.f = faults
        self._rng = random.Random(faults.seed)
        self.frozen: dict[str, float] = {}
        self.dropped = 0

    def active(self, elapsed: float) -> bool:
        return elapsed >= self.f.faults_after_s

    def drop(self, elapsed: float) -> bool:
        f = self.f.drop_fraction
        if f and self.active(elapsed) and self._rng.random() < f:
            self.dropped += 1
            return True
        return False

    def delay(self, elapsed: float) -> float:
        return self.f.delay_s if self.active(elapsed) else 0.0

    def freeze(self, name: str, value: float, elapsed: float) -> float:
        """The value the sensor reports: frozen at its first value once the fault starts."""
        if name not in self.f.freeze or not self.active(elapsed):
            return value
        return self.frozen.setdefault(name, value)

    def stuck(self, u: float, elapsed: float) -> float:
        """The input the spool really applies: stuck at stuck_u once the fault starts."""
        s = self.f.stuck_u
        return u if s is None or not self.active(elapsed) else s

    def heartbeat_stopped(self, elapsed: float) -> bool:
        t = self.f.stop_heartbeat_after_s
        return t is not None and elapsed >= t

    def should_die(self, elapsed: float) -> bool:
        t = self.f.die_after_s
        return t is not None and elapsed >= t
