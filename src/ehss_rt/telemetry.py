"""The telemetry ring: one sample per period, written by the loop thread, read by anyone.

Preallocated columns (one list per field) of fixed capacity; the loop overwrites slots in
place and then bumps `head`, so nothing is allocated per sample. A reader copies a range
of sequence numbers and re-checks `head` afterwards: samples the writer overwrote while
they were being copied are dropped, so a reader never sees a torn sample, only a gap in
`seq` (which it can count).

Small ints are decoded with tables: `state` indexes STATE_NAMES, `fault` indexes
FAULT_CODES (0 = none), both the supervisor's; `controller` indexes CONTROLLER_NAMES
(-1 = none), below. Readers are independent (each keeps its own next `seq`), so a
second reader (a recorder, a fault black box) reads beside the host link's.
"""

from __future__ import annotations

from typing import Any

from ehss_rt.controllers.gains import NAMES

# The state and fault tables are the supervisor's; imported here for readers that decode
# telemetry (and for code that imported them from here).
from ehss_rt.supervisor import (
    ACTIVE,
    FAULT,
    FAULT_CODES,
    FAULT_INDEX,
    INACTIVE,
    SHUTDOWN,
    STATE_NAMES,
    UNCONFIGURED,
)

# Controller names in a fixed order, so the index is stable across versions; names the
# registry knows beyond these are appended (sorted) at import.
_BASE_CONTROLLERS = ("pid", "pid-tuned", "dsc", "dsc-tuned", "nn", "proposed", "hold",
                     "nn-tuned", "proposed-tuned", "sysid", "proposed-robust")  # fmt: skip


def _controller_names() -> tuple[str, ...]:
    return (*_BASE_CONTROLLERS, *sorted(n for n in NAMES if n not in _BASE_CONTROLLERS))


CONTROLLER_NAMES: tuple[str, ...] = _controller_names()
CONTROLLER_INDEX: dict[str, int] = {n: i for i, n in enumerate(CONTROLLER_NAMES)}

RING_CAPACITY = 1 << 14  # 16384 samples: 16.4 s at 1 kHz


class TelemetryRing:
    """Single writer (the loop thread), any number of readers."""

    FIELDS = (
        "t",  # loop time [s]
        "seq",  # sample sequence number (one per period, from 0)
        "state",  # STATE_NAMES index
        "ref",  # x1d [m]
        "x",  # measured position x1 [m]
        "p1",  # chamber pressures [Pa]
        "p2",
        "u",  # valve command written [V]
        "e",  # tracking error x1 - x1d [m] (0 when not active)
        "controller",  # CONTROLLER_NAMES index
        "lateness_us",  # wake-up lateness [us]
        "compute_us",  # wake-up to end of rig.write, minus simulated physics [us]
        "fault",  # FAULT_CODES index of the latched fault (0 = none)
        "warn",  # warning bits (capacity.WARN_CAPACITY: trajectory_exceeds_capacity)
    )

    def __init__(self, capacity: int = RING_CAPACITY) -> None:
        if capacity < 1 or capacity & (capacity - 1):
            raise ValueError("telemetry capacity must be a power of two")
        self.capacity = capacity
        self._mask = capacity - 1
        z = [0.0] * capacity
        zi = [0] * capacity
        self.t = list(z)
        self.seq = list(zi)
        self.state = list(zi)
        self.ref = list(z)
        self.x = list(z)
        self.p1 = list(z)
        self.p2 = list(z)
        self.u = list(z)
        self.e = list(z)
        self.controller = list(zi)
        self.lateness_us = list(z)
        self.compute_us = list(z)
        self.fault = list(zi)
        self.warn = list(zi)
        self._cols = tuple(getattr(self, f) for f in self.FIELDS)
        self.head = 0  # next sequence number to be written

    def write(
        self,
        t: float,
        state: int,
        ref: float,
        x: float,
        p1: float,
        p2: float,
        u: float,
        e: float,
        controller: int,
        lateness_us: float,
        compute_us: float,
        fault: int,
        warn: int = 0,
    ) -> None:
        """Loop thread only: fill the slot, then publish it by bumping head."""
        seq = self.head
        i = seq & self._mask
        self.t[i] = t
        self.seq[i] = seq
        self.state[i] = state
        self.ref[i] = ref
        self.x[i] = x
        self.p1[i] = p1
        self.p2[i] = p2
        self.u[i] = u
        self.e[i] = e
        self.controller[i] = controller
        self.lateness_us[i] = lateness_us
        self.compute_us[i] = compute_us
        self.fault[i] = fault
        self.warn[i] = warn
        self.head = seq + 1

    def read(self, from_seq: int, max_n: int) -> tuple[dict[str, list], int]:
        """Columns of the samples [from_seq, from_seq + n) still in the ring, and the next
        sequence number to ask for. Overwritten samples are skipped (seq shows the gap)."""
        head = self.head
        # The slot of `head` may be being written right now, so the oldest safe sample
        # is head - capacity + 1.
        lo = max(from_seq, head - self.capacity + 1, 0)
        hi = min(head, lo + max(0, max_n))
        out: dict[str, list[Any]] = {}
        if hi <= lo:
            return {f: [] for f in self.FIELDS}, max(from_seq, lo)
        mask = self._mask
        a, b = lo & mask, hi & mask
        for f, col in zip(self.FIELDS, self._cols, strict=True):
            out[f] = col[a:b] if a < b else col[a:] + col[:b]
        # Samples the writer reached while we copied are torn: drop them from the front.
        safe_lo = self.head - self.capacity + 1
        if safe_lo > lo:
            drop = min(safe_lo - lo, hi - lo)
            for f in self.FIELDS:
                del out[f][:drop]
        return out, hi

    def last(self) -> dict[str, Any] | None:
        """The newest sample as a dict (None before the first period)."""
        cols, _ = self.read(self.head - 1, 1)
        if not cols["seq"]:
            return None
        return {f: cols[f][0] for f in self.FIELDS}


__all__ = [
    "ACTIVE",
    "CONTROLLER_INDEX",
    "CONTROLLER_NAMES",
    "FAULT",
    "FAULT_CODES",
    "FAULT_INDEX",
    "INACTIVE",
    "SHUTDOWN",
    "STATE_NAMES",
    "UNCONFIGURED",
    "TelemetryRing",
]
