"""The console's report of a started trajectory, as `ehss-host run` prints one: samples
per state from the start on, and the fault (code, message, period) if the axis faulted.

`ServiceLink` opens one on a `start` the service accepted, feeds it every telemetry
batch, and closes it when the status shows the motion over (the reference holds, or the
axis left the active state); the closing line goes to the page's event log.
"""

from __future__ import annotations

from collections import Counter
from typing import Any


class RunReport:
    def __init__(self, name: str, t0: float, state_names: list[str]) -> None:
        self.name = name
        self.t0 = t0  # loop time of the period that applied `start`
        self.names = state_names
        self.counts: Counter[int] = Counter()
        self.fault_seen = False
        self._fault_state = state_names.index("fault") if "fault" in state_names else 3

    def add(self, t: list[float], state: list[int]) -> None:
        for tt, st in zip(t, state, strict=True):
            if tt > self.t0:
                self.counts[st] += 1
                self.fault_seen |= st == self._fault_state

    def states(self) -> dict[str, int]:
        return {(self.names[i] if 0 <= i < len(self.names) else str(i)): n
                for i, n in sorted(self.counts.items())}

    def over(self, status: dict[str, Any]) -> bool:
        """The motion has ended (the reference holds, or the axis is not active)."""
        if not float(status.get("t", 0.0)) > self.t0:
            return False  # a status from before the start was applied
        ref = status.get("reference") or {}
        return str(status.get("state")) != "active" or ref.get("mode") == "hold"

    def summary(self, status: dict[str, Any]) -> dict[str, Any]:
        fault = status.get("fault") if (self.fault_seen or
                                        str(status.get("state")) == "fault") else None
        return {"name": self.name, "states": self.states(), "fault": fault}

    def line(self, status: dict[str, Any]) -> str:
        s = self.summary(status)
        states = ", ".join(f"{k} {v}" for k, v in s["states"].items()) or "no samples"
        text = f"run of {self.name} ended: samples per state: {states}"
        f = s["fault"]
        if f:
            text += (f"; AXIS FAULTED: {f.get('code')} at period {f.get('period')}: "
                     f"{f.get('message')} (send reset to clear it)")
        return text
