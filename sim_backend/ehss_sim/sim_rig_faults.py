"""Fault injection for the in-process simulated rig: what a broken sensor or valve does to
the samples and the spool, injected while the axis runs (the fault benchmark's seam).

`SimRig.inject(kind, value, samples=0)` arms one fault; `SimRig.clear_faults()` removes it.
With ``samples = N > 0`` the fault spoils the next N reads only and then ends by itself, as a
sensor glitch would (the file drill, ehss_sim.drill, arms faults that way). Each kind changes
what `read` returns or what the spool does, never the service's own code:

- ``freeze``: position value frozen, counter still advancing (a stuck read-out)
- ``missing``: no fresh sample (``fresh = False``, counter, time stamp and values
  repeated, as a driver re-returns its last sample when no frame came)
- ``nan``: position NaN
- ``x_range``: position jumps by `value` metres (beyond the stroke)
- ``p_range``: P1 reads `value` Pa (beyond the pressure range)
- ``stuck_valve``: the spool stays at `value` V whatever is written (a stuck spool)
- ``read_error``: `read` raises, as a broken device would
- ``status``: the rig reports status bits `value`
- ``slow``: every `read` takes `value` seconds longer (an I/O stall: loop overruns)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from ehss_rt.rig import Measurement, RigError

KINDS = ("freeze", "missing", "nan", "x_range", "p_range", "stuck_valve", "read_error", "status",
         "slow")


@dataclass
class SimFault:
    kind: str
    value: float = 0.0
    samples: int = 0  # reads to spoil, then the fault ends by itself; 0 = until cleared
    _frozen: float = math.nan
    _seq: int = -1
    _last: tuple[float, float, float, float] = (math.nan,) * 4
    injected: int = 0  # samples touched
    first_read: int = -1  # the rig's read count when the fault first touched a sample

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"sim fault: unknown kind {self.kind!r}; known: {list(KINDS)}")
        if self.samples < 0 or (self.samples and self.kind == "stuck_valve"):
            raise ValueError(f"sim fault: samples={self.samples} for {self.kind!r}; a count "
                             "of reads >= 0, and only for the sensor kinds (not stuck_valve)")

    @property
    def spent(self) -> bool:
        """A bounded fault that has spoiled all its samples (SimRig then drops it)."""
        return 0 < self.samples <= self.injected

    def on_read(self, m: Measurement) -> None:
        """Change this period's sample in place (SimRig.read)."""
        k = self.kind
        if k == "stuck_valve":
            return
        self.injected += 1
        if k == "freeze":
            if self._frozen != self._frozen:
                self._frozen = m.x
            m.x = self._frozen
        elif k == "missing":
            if self._seq < 0:
                self._seq, self._last = m.seq, (m.t, m.x, m.p1, m.p2)
            m.seq = self._seq
            m.t, m.x, m.p1, m.p2 = self._last
            m.fresh = False
        elif k == "nan":
            m.x = math.nan
        elif k == "x_range":
            m.x += self.value
        elif k == "p_range":
            m.p1 = self.value
        elif k == "read_error":
            raise RigError("injected", "sim rig: injected read failure")
        elif k == "status":
            m.status = int(self.value)
        elif k == "slow":
            time.sleep(self.value)

    def valve(self, u: float) -> float:
        """The spool command that really takes effect (SimRig.write)."""
        return self.value if self.kind == "stuck_valve" else u
