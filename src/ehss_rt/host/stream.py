"""`ehss-host stream`: play a file of `t_s x_m` setpoints on the service's stream,
keeping its buffer `lead` seconds ahead, and tell the truth about it afterwards: samples
per state from the stream's start, the fault if the axis faulted (the stream then
ends), and leaving through ehss_rt.host.exits.leave.

A new stream starts from where the axis holds; its first point must be reachable from
there within `velocity_max` (from `hello`). One that is not is refused here with the
fix, or, with `approach`, preceded by a smooth move (half-cosine, peak speed half of
velocity_max) and its times shifted to start after it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ehss_rt.channel.client import ChannelError, Client, Telemetry
from ehss_rt.host import exits
from ehss_rt.host.run import _Tally, _why, left_status, loop_rate

APPROACH_MIN_S = 0.2
APPROACH_STEP_S = 0.01  # the approach's setpoint spacing


@dataclass
class StreamResult:
    sent: int
    duration_s: float
    states: dict[str, int]
    fault: dict[str, Any] | None
    approach_s: float
    left: dict[str, Any] | None
    notes: list[str] = field(default_factory=list)

    @property
    def status(self) -> int:
        if self.fault is not None:
            return exits.FAULTED
        return exits.LINK_LOST if self.notes else exits.OK


def _from_x(st: dict[str, Any]) -> float:
    """Where a new stream starts: the reference held (else the measured position)."""
    ref = st.get("reference") or {}
    x = ref.get("hold_x") if ref.get("mode") == "hold" else None
    return float(x if x is not None else st.get("x") or 0.0)


def plan(points: list[list[float]], x_from: float, v_max: float, approach: bool
         ) -> tuple[list[list[float]], float]:
    """The points to send (shifted after an approach when asked) and the approach's
    length [s]; ChannelError `trajectory_start` with the fix when the first point is out
    of reach and no approach was asked for."""
    t1, x1 = points[0]
    dist = abs(x1 - x_from)
    if dist <= v_max * t1 * (1.0 - 1e-6) or dist <= 1e-9:
        return points, 0.0
    if not approach:
        need = dist / v_max
        raise ChannelError(
            "trajectory_start",
            f"the stream's first point (t = {t1:g} s, x = {x1 * 1e3:.3f} mm) is "
            f"{dist * 1e3:.3f} mm from where the axis holds ({x_from * 1e3:.3f} mm): at "
            f"velocity_max {v_max:g} m/s it is reached no sooner than t = {need:.4f} s. "
            "Add --approach (a smooth move there first), or make the file start at "
            f"x = {x_from:.6f} m or at t >= {need:.4f} s")
    span = max(APPROACH_MIN_S, math.pi * dist / v_max)  # peak speed v_max / 2
    n = max(2, math.ceil(span / APPROACH_STEP_S))
    ramp = [[span * i / n, x_from + (x1 - x_from) * (1.0 - math.cos(math.pi * i / n)) / 2.0]
            for i in range(1, n)]
    shift = span - t1
    return ramp + [[t + shift, x] for t, x in points], span


def stream_points(client: Client, tlm: Telemetry, points: list[list[float]], *,
                  controller: str | None, lead: float, approach: bool, on_exit: str,
                  max_chunk: int, say: Callable[[str], None] | None = None
                  ) -> StreamResult:
    hello = client.hello()
    config = client.request("config")
    rate = loop_rate(hello, config)
    limits = hello.get("limits") or {}
    v_max = float(limits.get("velocity_max") or config["supervisor"]["velocity_max"])
    tally = _Tally(list(hello.get("state_names") or ()), 1.0 / rate, 0.0, False)
    notes: list[str] = []
    sent = 0
    approach_s = 0.0
    seq_from: int | None = None

    def drain(timeout: float) -> None:
        got = tlm.recv(timeout)
        while got is not None:
            if got[0] == "telemetry" and seq_from is not None:
                cols = got[1]["cols"]
                i = next((j for j, q in enumerate(cols["seq"]) if q >= seq_from), None)
                if i is not None:
                    tally({k: v[i:] for k, v in cols.items()})
            got = tlm.recv(0.0)

    if not tlm.wait_connected(3.0):
        raise ChannelError("timeout", "no telemetry from the service within 3 s")
    client.claim()
    try:
        st = client.status()
        if str(st.get("state")) == "fault":
            f = st.get("fault") or {}
            raise ChannelError("faulted", f"the axis is in fault ({f.get('code')}: "
                               f"{f.get('message')}); clear it with `ehss-host send reset`")
        if controller:
            client.request("select_controller", name=controller)
        if str(st.get("state")) != "active":
            client.request("activate")
        st = client.status()
        pts, approach_s = plan(points, _from_x(st), v_max, approach)
        seq_from = int(st.get("seq") or 0)
        t0 = time.monotonic()
        while sent < len(pts) and tally.fault_seq is None:
            horizon = time.monotonic() - t0 + lead
            chunk: list[list[float]] = []
            while sent < len(pts) and pts[sent][0] <= horizon and len(chunk) < max_chunk:
                chunk.append(pts[sent])
                sent += 1
            if chunk:
                try:
                    client.request("stream_setpoints", points=chunk)
                except ChannelError as exc:  # a fault makes the axis inactive: not_active
                    if exc.code != "not_active" or \
                            str(left_status(client).get("state")) != "fault":
                        raise
                    break
            drain(0.0 if chunk else 0.01)
            if client.claim_lost:
                notes.append("claim lost during the stream (heartbeat failed)")
                break
        # Let the stream play out on the service's clock: the axis then holds the last
        # setpoint (not wherever a lagging axis happens to be).
        end = time.monotonic() + pts[-1][0] + 5.0
        while (time.monotonic() < end and tally.fault_seq is None and not notes
               and sent == len(pts)):
            ref = client.status().get("reference", {})
            if ref.get("mode") != "stream" or ref.get("t", 0.0) >= pts[-1][0]:
                break
            drain(0.02)
        # every sample up to now, so that the counts (and a fault) are complete
        upto = int(client.status().get("seq") or 0)
        end = time.monotonic() + 3.0
        while (tlm.next_seq or 0) < upto and time.monotonic() < end:
            drain(0.05)
    except BaseException as exc:
        left = exits.leave(client, on_exit, _why(exc))
        if say is not None:
            say(left["said"])
        raise
    left = exits.leave(client, on_exit, "end of the stream")
    if say is not None:
        say(left["said"])
    final = left_status(client)
    fault = None
    if tally.fault_seq is not None or str(final.get("state")) == "fault":
        fault = dict(final.get("fault") or {"code": "?", "message": "state fault seen"})
        if tally.end_t is not None:
            fault["t_run"] = round(tally.end_t, 6)
    return StreamResult(sent, pts[-1][0] if sent else 0.0, tally.states(), fault,
                        approach_s, left, notes)


__all__ = ["StreamResult", "plan", "stream_points"]
