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
from typing import TYPE_CHECKING, Any, ClassVar, Literal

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
    """``[rig]``: which backend, that backend's own options (it validates them), and the
    axis frame every backend shares, applied once in `Rig.read` / `Rig.write`.

    The frame is the model's (eq. (3)-(4)): +x is the way the piston moves when chamber 1
    (p1) fills, and a positive command u fills chamber 1. `ehss-rt commission check`
    measures all three signs with a small open-loop pulse and names the key to change.
    """

    model_config = ConfigDict(extra="forbid")

    backend: str = Field("sim", description="entry-point name in the ehss_rt.rigs group")
    options: dict[str, Any] = Field(
        default_factory=dict, description="the backend's own options, validated by it"
    )
    position_offset: float = Field(
        0.0, ge=-10.0, le=10.0,
        description="the position sensor's reading at the axis's x = 0 [m] (mid-stroke): "
        "x = position_sign * (reading - position_offset)",
    )
    position_sign: Literal[1, -1] = Field(
        1, description="+1 when the sensor's reading grows as chamber 1 fills, else -1"
    )
    valve_polarity: Literal[1, -1] = Field(
        1, description="+1 when a positive command fills chamber 1 (p1 rises), else -1: "
        "every command is multiplied by it before the backend sees it"
    )
    chambers_swapped: bool = Field(
        False, description="the backend's p1 is the chamber that pushes towards -x: swap them"
    )

    @property
    def identity_frame(self) -> bool:
        return (self.position_offset == 0.0 and self.position_sign == 1
                and self.valve_polarity == 1 and not self.chambers_swapped)  # fmt: skip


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
    # the axis frame (RigConfig): None = the backend's own (identity), no cost per period
    _frame: tuple[float, float, float, bool] | None = None
    _framed: Measurement | None = None
    _cmd: Command | None = None

    def set_frame(self, rig: RigConfig) -> None:
        """Apply [rig] position_offset, position_sign, valve_polarity, chambers_swapped
        in `read` and `write` (the service calls it once, for every backend)."""
        if rig.identity_frame:
            self._frame = None
            return
        self._frame = (float(rig.position_sign), rig.position_offset,
                       float(rig.valve_polarity), rig.chambers_swapped)  # fmt: skip
        self._framed = Measurement()
        self._cmd = Command()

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
        m = self._read()
        if self._frame is None:
            return m
        # a copy in the axis frame: the backend may return (and update) the same object
        sign, offset, _, swapped = self._frame
        out = self._framed
        assert out is not None
        out.copy_from(m)
        out.x = sign * (m.x - offset)
        if swapped:
            out.p1, out.p2 = m.p2, m.p1
        return out

    def write(self, command: Command) -> None:
        if not self.is_open:
            raise RigError("not_open", f"{self.name} rig write before open()")
        if self._frame is None or self._frame[2] > 0.0:
            self._write(command)
            return
        cmd = self._cmd
        assert cmd is not None
        cmd.u, cmd.enable, cmd.seq = -command.u, command.enable, command.seq
        self._write(cmd)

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
