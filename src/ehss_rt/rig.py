"""The Rig interface: what every backend (simulated plant, CAN driver, real hardware)
implements, and the records that cross it once per period.

A backend writes `open`, `read`, `write`, `safe_output` and `close`. Limits, timing and
safety are not its business: the supervisor and the loop own those. Backends are found
by name through the ``ehss_rt.rigs`` entry-point group, as python-can finds its
interfaces, so the core never imports ``drivers/`` or ``sim_backend/``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from ehss_rt.errors import CodedError

if TYPE_CHECKING:
    from ehss_rt.config import Config

ENTRY_POINT_GROUP = "ehss_rt.rigs"


class RigError(CodedError):
    """A backend's I/O failed. The loop turns it into a latched fault."""


@dataclass(slots=True)
class Measurement:
    """One period's sample. A backend may return the same object every period, updated
    in place (the loop copies what it keeps), so nothing is allocated per period."""

    t: float = 0.0  # the rig's own timestamp [s]
    seq: int = 0  # the rig's sample counter
    x: float = 0.0  # piston position y [m]
    p1: float = 0.0  # chamber pressures [Pa]
    p2: float = 0.0
    force: float = math.nan  # measured load force [N]; NaN when the rig has no load cell
    fresh: bool = True  # False: the backend knows this sample is stale or missing
    status: int = 0  # backend status bits (0 = all good); meaning is the backend's

    def copy_from(self, other: Measurement) -> None:
        self.t, self.seq, self.x = other.t, other.seq, other.x
        self.p1, self.p2, self.force = other.p1, other.p2, other.force
        self.fresh, self.status = other.fresh, other.status


@dataclass(slots=True)
class Command:
    """One period's valve command."""

    u: float = 0.0  # valve input [V], |u| <= u_max
    enable: bool = False  # False: the valve drives its spool to the null position
    seq: int = 0


class RigConfig(BaseModel):
    """``[rig]``: which backend, and that backend's own options (it validates them)."""

    model_config = ConfigDict(extra="forbid")

    backend: str = Field("sim", description="entry-point name in the ehss_rt.rigs group")
    options: dict[str, Any] = Field(
        default_factory=dict, description="the backend's own options, validated by it"
    )


class Rig(ABC):
    """A servo axis: valve in, position and pressures out.

    Shared behaviour lives here, as python-can's BusABC keeps it out of its interfaces:
    `open` (re-opening closes first), the open guard on `read`/`write` (RigError
    ``not_open``), `safe_output` only while open and never raising, an idempotent
    `close` that applies the safe output first, and the context manager. A backend
    writes only its own I/O: `_open_io`, `_read`, `_write`, `_safe_output`, `_close_io`
    (and `stats`, `from_config`, the optional lifecycle hooks).
    """

    name: ClassVar[str] = "abstract"
    # A simulated backend sets this and keeps `plant_s`, the seconds this period spent
    # integrating its plant, which the service keeps out of the loop's compute time.
    simulates_physics: ClassVar[bool] = False
    plant_s: float = 0.0
    is_open: bool = False

    @classmethod
    @abstractmethod
    def from_config(cls, config: Config) -> Rig:
        """Build the backend from the whole service config (it reads what it needs)."""

    # --- the backend's own I/O -----------------------------------------------------------
    @abstractmethod
    def _open_io(self) -> None:
        """Bring the I/O up with the valve at null. Raise RigError on failure."""

    @abstractmethod
    def _read(self) -> Measurement:
        """This period's sample. Must not block longer than a period."""

    @abstractmethod
    def _write(self, command: Command) -> None:
        """Send this period's valve command."""

    @abstractmethod
    def _safe_output(self) -> None:
        """Drive the valve to its defined safe state (spool null, enable off) by itself."""

    @abstractmethod
    def _close_io(self) -> None:
        """Release the I/O (the valve is already at null)."""

    # --- shared behaviour ----------------------------------------------------------------
    def open(self) -> None:
        if self.is_open:
            self.close()  # re-open: release the old I/O first
        self._open_io()
        self.is_open = True

    def read(self) -> Measurement:
        if not self.is_open:
            raise RigError("not_open", f"{self.name} rig read before open()")
        return self._read()

    def write(self, command: Command) -> None:
        if not self.is_open:
            raise RigError("not_open", f"{self.name} rig write before open()")
        self._write(command)

    def safe_output(self) -> None:
        """The valve to its safe state, while open; an I/O error here is raised for the
        caller to count (the supervisor counts it and keeps the fault latched)."""
        if self.is_open:
            self._safe_output()

    def close(self) -> None:
        """Valve at null, then the I/O released (even if the safe output failed: that
        error is raised afterwards). Closing a closed rig does nothing."""
        if not self.is_open:
            return
        self.is_open = False
        try:
            self._safe_output()
        finally:
            self._close_io()

    def __enter__(self) -> Rig:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> dict[str, Any]:
        """Backend counters for health telemetry (frames, rejects, ...)."""
        return {}

    # --- lifecycle hooks: the supervisor calls them on its transitions (loop thread,
    # between periods; keep them bounded). A device with its own state machine (a CiA
    # 402/408 valve drive) walks it here; the defaults do nothing.
    def on_activate(self) -> None:  # noqa: B027 (a hook: doing nothing is the default)
        """inactive -> active, before the first enabled command. Raise to refuse."""

    def on_deactivate(self) -> None:  # noqa: B027 (a hook: doing nothing is the default)
        """active -> inactive; the supervisor applies safe_output right after."""

    def on_reset(self) -> None:  # noqa: B027 (a hook: doing nothing is the default)
        """fault -> inactive (a `reset`): clear the device's own fault. Raise to refuse."""

    def on_fault(self) -> None:  # noqa: B027 (a hook: doing nothing is the default)
        """A fault latched; called before the safe output (errors are counted)."""


def available_backends() -> list[str]:
    return sorted(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def load_backend(name: str) -> type[Rig]:
    """Find a Rig class by its entry-point name; unknown names are one clear error."""
    found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not found:
        raise ValueError(
            f"rig.backend: unknown backend {name!r}; installed: {available_backends()}"
        )
    cls = found[0].load()
    if not (isinstance(cls, type) and issubclass(cls, Rig)):
        raise ValueError(f"rig.backend: {name!r} does not name a Rig subclass")
    return cls
