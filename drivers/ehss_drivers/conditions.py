"""Fault conditions of a cyclic CAN driver (the DBC ``CanRig`` and the ``CanopenRig``):
what started this period is queued and raised once, as one ``RigError``, at the end of
``read``/``write``; persistent conditions (a lost heartbeat, too many rejects) are raised
at onset only and stay listed until they clear."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from ehss_rt.rig import RigError


class Conditions:
    """Owns the pending faults and the active conditions of one driver."""

    def __init__(self) -> None:
        self.pending: list[tuple[str, str]] = []  # (code, message) raised at end of read
        self.active: set[str] = set()  # persistent conditions (edge-raised once)
        self.raised = 0

    def queue(self, code: str, message: str) -> None:
        self.pending.append((code, message))

    def raise_once(self, key: str, message: str) -> None:
        if key not in self.active:
            self.active.add(key)
            self.queue(key, message)

    def raise_pending(self) -> None:
        """One RigError for everything that started this period (the first code leads)."""
        if self.pending:
            code = self.pending[0][0]
            message = "; ".join(f"{c}: {m}" if i else m for i, (c, m) in enumerate(self.pending))
            self.raised += len(self.pending)
            self.pending.clear()
            raise RigError(code, message)

    def heartbeats(self, last: dict[str, float], now: float, timeout: float,
                   prefix: str = "heartbeat_lost_") -> None:
        """A node whose last heartbeat is older than `timeout` [s] (0 = off) is lost."""
        if timeout <= 0.0:
            return
        for role, t in last.items():
            key = f"{prefix}{role}"
            if now - t > timeout:
                self.raise_once(key, f"no {role} heartbeat for {now - t:.3f} s "
                                f"(heartbeat_timeout_s {timeout})")
            else:
                self.active.discard(key)

    def window(self, key: str, events: deque[int], period: int, window: int, what: str,
               detail: Callable[[], str] | None = None) -> None:
        """`events` (period numbers, maxlen = the limit) all within `window` periods: a
        fault; the condition clears `window` periods after the last event."""
        if events and len(events) == events.maxlen:
            if period - events[0] < window:
                events.clear()
                self.active.add(key)
                tail = f": {detail()}" if detail is not None else ""
                self.queue(key, f"{events.maxlen} {what} within {window} periods{tail}")
        elif key in self.active and (not events or period - events[-1] >= window):
            self.active.discard(key)
