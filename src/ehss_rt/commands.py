"""The command table: every operation of the service, `{op: Op}`, each with its
`prepare` (the caller's thread: validation and every build that may be slow or fail)
and its `apply` (the loop thread, at the end of a period: small, bounded swaps).

This is the single list of operations: `Service.call` dispatches through it, the host
link (ehss_rt.channel.server) forwards the ops marked `claimed` from the client holding
the claim, and a client can list names, summaries and argument models (`describe`).

Every request gets exactly one answer: its result, or a ServiceError whose code is
chosen where it is raised; a refused request changes nothing on the rig.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ehss_rt.errors import ServiceError
from ehss_rt.reference.selector import REF_HOLD, REF_STREAM, Trajectory
from ehss_rt.reference.stream import StreamError
from ehss_rt.supervisor import ACTIVE, FAULT, STATE_NAMES

if TYPE_CHECKING:
    from pydantic import BaseModel

    from ehss_rt.service import Service

COMMANDS_PER_PERIOD = 4  # requests applied at the end of one period, at most

Prepare = Callable[["Service", dict], Any]
Apply = Callable[["Service", dict, Any], dict]


@dataclass(frozen=True, slots=True)
class Op:
    """One operation. `apply` None: answered on the caller's thread (read-outs);
    `claimed`: the host link forwards it from the client holding the claim."""

    name: str
    summary: str
    prepare: Prepare | None = None
    apply: Apply | None = None
    claimed: bool = False

    @property
    def request_model(self) -> type[BaseModel] | None:
        """The host link's pydantic model of this request (its fields are the args)."""
        from ehss_rt.channel.messages import REQUEST_MODELS

        return REQUEST_MODELS.get(self.name)


class Request:
    """One queued call: built on the caller's thread, answered by the loop."""

    __slots__ = ("args", "cancelled", "done", "error", "event", "op", "prepared", "result",
                 "t_applied", "t_queued")

    def __init__(self, op: Op, args: dict, prepared: Any) -> None:
        self.op = op
        self.args = args
        self.prepared = prepared
        self.result: dict | None = None
        self.error: ServiceError | None = None
        self.event = threading.Event()
        self.cancelled = False
        self.done = False
        # perf_counter times: put on the queue (caller), applied (loop); a host link's
        # per-stage timing of a round trip (ChannelServer.stages) reads them
        self.t_queued = 0.0
        self.t_applied = 0.0


# ===================================================================== handlers ========
def _activate(svc: Service, a: dict, prep: Any) -> dict:
    sup, p = svc.sup, svc.core
    if sup.state == FAULT:
        raise ServiceError("faulted", f"latched fault {sup.fault_text()}: reset first")
    if sup.state == ACTIVE:  # already: the axis goes on as it is, holding or moving
        return {"state": "active", "hold_x": p.selector.hold_x}
    if not p.ready:
        raise ServiceError("no_measurement", "no good measurement to start from")
    p.activate(svc.t)  # bumpless from the valve at null
    sup.heartbeat(svc.t)
    sup.transition("activate")
    return {"state": "active", "hold_x": p.selector.hold_x}


def _deactivate(svc: Service, a: dict, prep: Any) -> dict:
    sup, p = svc.sup, svc.core
    if sup.state == ACTIVE:
        p.slot.drop_old()
        p.selector.hold(p.s.x1)
        sup.transition("deactivate")  # valve null now, never the last command
    return {"state": STATE_NAMES[sup.state]}


def _reset(svc: Service, a: dict, prep: Any) -> dict:
    sup, p = svc.sup, svc.core
    if sup.state == FAULT:
        was = sup.fault_text()
        sup.transition("reset")
        p.selector.hold(p.s.x1)
        return {"state": "inactive", "cleared": was}
    return {"state": STATE_NAMES[sup.state]}


def _prepare_select(svc: Service, a: dict) -> Any:
    return svc.core.slot.build(a.get("name"))


def _select(svc: Service, a: dict, prep: Any) -> dict:
    name, ctrl = prep
    # bumpless: reset from the state and the command applied, in the next period (the
    # one it first steps in), then fade from the current law (ehss_rt.controller_slot)
    svc.core.slot.select(name, ctrl, svc.sup.state == ACTIVE)
    return {"controller": name}


def _prepare_gains(svc: Service, a: dict) -> Any:
    slot = svc.core.slot
    return slot.merged_gains(a.get("controller", slot.name), a.get("gains"))


def _set_gains(svc: Service, a: dict, prep: Any) -> dict:
    name, gains = prep
    applied = svc.core.slot.store_gains(name, gains)
    return {"controller": name, "gains": gains.model_dump(), "applied": applied}


def _prepare_load(svc: Service, a: dict) -> Any:
    return svc.core.selector.load(a.get("spec"), a.get("duration"), a.get("approach", False))


def _load(svc: Service, a: dict, prep: Trajectory) -> dict:
    p = svc.core
    if svc.sup.state == ACTIVE and not prep.approach:
        p.selector.check_start("load_trajectory", prep.x0, p.s.x1)
    p.selector.stage(prep)
    lo, hi, vmax, amax = prep.bounds
    return {
        "name": prep.name,
        "duration": prep.duration,
        "bounds": {"x_min": lo, "x_max": hi, "v_max": vmax, "a_max": amax},
    }


def _prepare_start(svc: Service, a: dict) -> Any:
    p = svc.core
    return p.selector.plan_start(a.get("approach", False), p.s.x1)


def _start(svc: Service, a: dict, prep: Trajectory | None) -> dict:
    sup, p = svc.sup, svc.core
    sel = p.selector
    if sup.state != ACTIVE:
        raise ServiceError("not_active", f"start: state is {STATE_NAMES[sup.state]}")
    loaded = sel.loaded
    if loaded is None:
        raise ServiceError("no_trajectory", "start: load a trajectory first")
    if prep is None:
        traj = loaded
        sel.check_start("start", loaded.x0, p.s.x1)
    else:
        if prep.base is not loaded:
            raise ServiceError(
                "bad_args",
                "start: another trajectory was loaded "
                "while the approach was planned; send start again",
            )
        traj = prep
        sel.check_start("start (approach planned from here)", prep.x0, p.s.x1)
    p.start(traj, svc.t)
    return {
        "name": traj.name, "t0": svc.t, "duration": traj.duration, "approach_s": traj.approach_s
    }


def _stop(svc: Service, a: dict, prep: Any) -> dict:
    p = svc.core
    sel = p.selector
    if sel.mode != REF_HOLD:
        sel.sample(svc.t, p.r)
        sel.hold(p.r.xd)
    return {"hold_x": sel.hold_x}


def _hold(svc: Service, a: dict, prep: Any) -> dict:
    sup, p = svc.sup, svc.core
    if sup.state != ACTIVE:
        raise ServiceError("not_active", f"hold: state is {STATE_NAMES[sup.state]}")
    p.selector.hold(p.s.x1)
    return {"hold_x": p.selector.hold_x}


def _prepare_stream(svc: Service, a: dict) -> Any:
    sc = svc.config.supervisor
    sel = svc.core.selector
    x_from = None
    if sel.mode != REF_STREAM:
        last = svc.telemetry.last()
        x_from = sel.hold_x if last is None else last["ref"]
    try:
        pts = sel.stream.validate(
            a.get("points"), sc.stroke_min, sc.stroke_max, sc.velocity_max, x_from
        )
    except StreamError as exc:
        raise ServiceError(exc.code, exc.message) from None
    if svc.sup.state != ACTIVE:
        raise ServiceError("not_active", "stream_setpoints: activate first")
    sel.stream.append(pts)  # published to the loop (SPSC ring)
    return len(pts)


def _stream(svc: Service, a: dict, prep: Any) -> dict:
    p = svc.core
    sel = p.selector
    if svc.sup.state != ACTIVE:
        sel.stream.clear()
        raise ServiceError("not_active", f"stream_setpoints: state is {STATE_NAMES[svc.sup.state]}")
    if sel.mode != REF_STREAM:
        sel.sample(svc.t, p.r)
        sel.start_stream(p.r.xd, svc.t)
    st = sel.stream
    t = svc.t - sel.stream_t0
    return {"accepted": prep, "buffered": st.buffered, "t_end": st.t_end, "t": t}


def _heartbeat(svc: Service, a: dict, prep: Any) -> dict:
    svc.sup.heartbeat(svc.t)
    return {"t": svc.t}


def _prepare_watchdog(svc: Service, a: dict) -> Any:
    to = a.get("timeout_s")
    if to is not None and (
        not isinstance(to, int | float) or not math.isfinite(to) or not 0 < to <= 3600
    ):
        raise ServiceError("bad_args", "set_host_watchdog: timeout_s in (0, 3600] or None")
    return None if to is None else float(to)


def _watchdog(svc: Service, a: dict, prep: float | None) -> dict:
    svc.sup.set_host_watchdog(prep, svc.t)
    return {"timeout_s": prep}


OPS: dict[str, Op] = {
    op.name: op
    for op in (
        Op("activate", "inactive -> active: hold the measured position", None, _activate, True),
        Op("deactivate", "active -> inactive: valve null", None, _deactivate, True),
        Op("select_controller", "switch the control law (bumpless while active)",
           _prepare_select, _select, True),
        Op("set_gains", "new gains for a law (the running one now, others when selected)",
           _prepare_gains, _set_gains, True),
        Op("load_trajectory", "check and load a trajectory (spec, duration, approach)",
           _prepare_load, _load, True),
        Op("start", "run the loaded trajectory (approach: prepend an approach move)",
           _prepare_start, _start, True),
        Op("stop", "end the trajectory or stream: hold where the reference is", None, _stop,
           True),
        Op("hold", "hold the measured position", None, _hold, True),
        Op("stream_setpoints", "append [t, x] setpoints to the stream (starts it)",
           _prepare_stream, _stream, True),
        Op("reset", "clear a latched fault: fault -> inactive", None, _reset, True),
        Op("heartbeat", "feed the host watchdog", None, _heartbeat),
        Op("set_host_watchdog", "arm (timeout_s) or disarm (None) the host watchdog",
           _prepare_watchdog, _watchdog),
        Op("status", "state, fault, controller, reference, trajectory"),
        Op("health", "loop timing, faults, commands, rig counters"),
    )
}  # fmt: skip


def describe() -> list[dict[str, Any]]:
    """The table for a client building forms: name, summary, argument fields."""
    out = []
    for op in OPS.values():
        model = op.request_model
        fields = {} if model is None else {
            k: str(f.annotation) for k, f in model.model_fields.items()
            if k not in ("v", "id", "type")
        }  # fmt: skip
        out.append({"name": op.name, "summary": op.summary, "claimed": op.claimed,
                    "args": fields})  # fmt: skip
    return out


__all__ = ["COMMANDS_PER_PERIOD", "OPS", "Op", "Request", "describe"]
