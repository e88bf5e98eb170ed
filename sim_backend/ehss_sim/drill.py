"""Fault drill for the simulated rig: make a running `ehss-rt serve` see a bad sensor
sample on demand, so an operator (or a browser test) can rehearse a fault and its reset.

``[rig.options] fault_file = "PATH"``: every `check_every` reads the rig looks for PATH
(one `stat`, about 1 us). When it exists, its first word names the fault, the file is
removed and the next sample(s) carry it once:

    nan           p1 is NaN                        -> nonfinite_measurement
    out_of_range  x reads 0.5 m (beyond the stroke) -> out_of_range
    stale         10 samples flagged not fresh      -> stale
    status        status bits 0x10 (a device error) -> rig_status

    echo out_of_range > /tmp/ehss-drill    # the service latches, reset clears it

The plant itself is untouched: after the drill the samples are good again, as after a
real sensor glitch, and only the latched fault remains until `reset`.
"""

from __future__ import annotations

import contextlib
import math
import os

from ehss_rt.rig import Measurement

DRILLS = ("nan", "out_of_range", "stale", "status")
STALE_SAMPLES = 10  # more than any sane [supervisor] max_stale_periods


class FaultDrill:
    def __init__(self, path: str, check_every: int = 100) -> None:
        self.path = path
        self.check_every = check_every
        self._count = 0
        self._mode = ""
        self._left = 0  # samples still to spoil
        self._spoiled = False
        self.drills = 0

    def apply(self, m: Measurement) -> None:
        """Spoil `m` in place when a drill is running or its file has just appeared."""
        self._count += 1
        if self._left == 0:
            if self._spoiled:  # the plant refills x, p1, p2 only: undo flags ourselves
                m.fresh, m.status, self._spoiled = True, 0, False
            if self._count % self.check_every == 0:
                self._poll()
            if self._left == 0:
                return
        self._spoiled = True
        self._left -= 1
        mode = self._mode
        if mode == "nan":
            m.p1 = math.nan
        elif mode == "out_of_range":
            m.x = 0.5
        elif mode == "stale":
            m.fresh = False
        else:
            m.status = 0x10

    def _poll(self) -> None:
        try:
            with open(self.path) as fh:
                words = fh.read(64).split()
        except OSError:
            return  # no drill asked for (the common case)
        with contextlib.suppress(OSError):
            os.remove(self.path)
        mode = words[0] if words else "nan"
        if mode not in DRILLS:
            mode = "nan"  # an unknown word still makes a fault rather than nothing
        self._mode = mode
        self._left = STALE_SAMPLES if mode == "stale" else 1
        self.drills += 1
