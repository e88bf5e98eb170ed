"""Fault drill for the simulated rig: make a running `ehss-rt serve` see a bad sensor
sample on demand, so an operator (or a browser test) can rehearse a fault and its reset.

``[rig.options] fault_file = "PATH"``: every `check_every` reads the rig looks for PATH
(one `stat`, about 1 us). When it exists, its first word names the fault, the file is
removed and the rig arms that fault through its one injection seam,
`SimRig.inject(kind, value, samples)` (ehss_sim.sim_rig_faults), for the next sample(s) only:

    word          SimFault (kind, value, samples)   the service trips on
    nan           nan, -, 1: x is NaN               nonfinite_measurement
    out_of_range  x_range, +0.5 m, 1 (past stroke)  out_of_range
    stale         missing, -, 10: not fresh         stale
    status        status, 0x10, 1 (a device error)  rig_status

    echo out_of_range > /tmp/ehss-drill    # the service latches, reset clears it

An unknown or missing word still drills `nan`: a drill asked for is never silently nothing.
The plant itself is untouched: after the drill the samples are good again, as after a
real sensor glitch, and only the latched fault remains until `reset`.
"""

from __future__ import annotations

import contextlib
import os

STALE_SAMPLES = 10  # more than any sane [supervisor] max_stale_periods
# drill word -> SimFault (kind, value, samples)
DRILLS: dict[str, tuple[str, float, int]] = {
    "nan": ("nan", 0.0, 1),
    "out_of_range": ("x_range", 0.5, 1),
    "stale": ("missing", 0.0, STALE_SAMPLES),
    "status": ("status", float(0x10), 1),
}


class FaultDrill:
    """The trigger only: `poll` says which fault to arm when the drill file appears."""

    def __init__(self, path: str, check_every: int = 100) -> None:
        self.path = path
        self.check_every = check_every
        self._count = 0
        self.drills = 0

    def poll(self) -> tuple[str, float, int] | None:
        """Once every `check_every` calls (one per read): the fault the file asks for."""
        self._count += 1
        if self._count % self.check_every:
            return None
        try:
            with open(self.path) as fh:
                words = fh.read(64).split()
        except OSError:
            return None  # no drill asked for (the common case)
        with contextlib.suppress(OSError):
            os.remove(self.path)
        self.drills += 1
        return DRILLS.get(words[0] if words else "nan", DRILLS["nan"])
