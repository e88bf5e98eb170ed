"""One recorded run through the service, as `ehss-host run` does it (usable as a library):

claim -> select controller -> load trajectory -> activate -> start -> record every sample
for `duration` seconds at the service's loop rate (from `hello`) -> leave (stop, then hold
or deactivate, then release: ehss_rt.host.exits.leave) -> the paper's indices (M_e, mu,
sigma) over the tracking window, from the recorded telemetry.

The result tells the truth about the run: samples per state, the fault (code, message,
period) when the axis faulted, the indices over the window before the fault (labelled
so), and its exit status (ehss_rt.host.exits).
"""

from __future__ import annotations

import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ehss_rt import __version__
from ehss_rt.channel.client import ChannelError, Client, Telemetry
from ehss_rt.host import exits
from ehss_rt.host.recorded_run import Recording

Progress = Callable[[float, Recording], None]
FAULT_TAIL_S = 0.1  # recorded after a fault: the safe reaction, then the run ends
SILENT_S = 3.0  # no telemetry this long: the service is lost (it publishes every 10 ms)


@dataclass
class RunResult:
    recording: Recording
    indices: dict[str, Any] | None
    lost: int
    expected: int
    wall_s: float
    notes: list[str] = field(default_factory=list)
    states: dict[str, int] = field(default_factory=dict)  # recorded samples per state
    fault: dict[str, Any] | None = None  # {code, message, period, t, reaction, t_run}
    rate_hz: float = 1000.0
    left: dict[str, Any] | None = None  # what leaving did (exits.leave)
    link_lost: bool = False

    @property
    def status(self) -> int:
        """The exit status (ehss_rt.host.exits): faulted > link lost > samples lost."""
        if self.fault is not None:
            return exits.FAULTED
        if self.link_lost:
            return exits.LINK_LOST
        if self.lost or len(self.recording) != self.expected:
            return exits.SAMPLES_LOST
        return exits.OK

    def summary(self) -> dict[str, Any]:
        return {"samples": len(self.recording), "expected": self.expected, "lost": self.lost,
                "gaps": self.recording.gaps(), "wall_s": round(self.wall_s, 3),
                "rate_hz": self.rate_hz, "states": self.states, "fault": self.fault,
                "indices": self.indices, "notes": self.notes, "left": self.left,
                "exit_status": self.status}


class _Tally:
    """Sees every recorded slice: samples per state, the first sample not active (the
    end of the tracking window), and (streamed recordings) the running indices."""

    def __init__(self, state_names: list[str], period_s: float, t_start: float,
                 streaming: bool) -> None:
        self.names = state_names
        self.active = state_names.index("active") if "active" in state_names else 2
        self.faulted = state_names.index("fault") if "fault" in state_names else 3
        self.period_s = period_s
        self.counts: Counter[int] = Counter()
        self.t_off: float | None = None  # loop time of run time 0
        self.end_seq: int | None = None  # first sample out of the tracking window
        self.end_t: float | None = None  # its run time
        self.fault_seq: int | None = None
        self.running: Any = None
        if streaming:
            from ehss_rt.host.running_indices import RunningIndices

            self.running = RunningIndices(t_start)

    def __call__(self, cols: dict[str, list[Any]]) -> None:
        if self.t_off is None:
            self.t_off = cols["t"][0] - self.period_s  # the first sample is one period in
        for q, tt, st, xx, rr, uu in zip(cols["seq"], cols["t"], cols["state"], cols["x"],
                                         cols["ref"], cols["u"], strict=True):
            self.counts[st] += 1
            if self.end_seq is None and st != self.active:
                self.end_seq, self.end_t = q, tt - self.t_off
            if self.fault_seq is None and st == self.faulted:
                self.fault_seq = q
            if self.running is not None and self.end_seq is None:
                self.running.add(tt - self.t_off, xx, rr, uu)

    def states(self) -> dict[str, int]:
        return {(self.names[i] if 0 <= i < len(self.names) else str(i)): n
                for i, n in sorted(self.counts.items())}


def loop_rate(hello: dict[str, Any], config: dict[str, Any]) -> float:
    """The service's loop rate [Hz]: from `hello`, or its config (older services)."""
    rate = hello.get("rate_hz") or (config.get("loop") or {}).get("rate_hz")
    if not rate or not float(rate) > 0.0:
        raise ChannelError("bad_args", "the service reports no loop rate (hello.rate_hz)")
    return float(rate)


def run_trajectory(client: Client, tlm: Telemetry, spec: dict[str, Any], controller: str,
                   duration: float, *, rate_hz: float | None = None, t_start: float = 0.0,
                   progress: Progress | None = None,
                   meta: dict[str, Any] | None = None, approach: bool = False,
                   writer: Any = None, on_exit: str = "deactivate",
                   say: Callable[[str], None] | None = None) -> RunResult:
    """Run `spec` with `controller` for `duration` s and record every telemetry sample.

    The recording starts at the sample in which the loop applied `start` (the service
    reports its sequence number) and holds exactly duration * rate samples (the rate is
    the service's, from `hello`; `rate_hz` overrides it) unless some were lost, which is
    counted, never hidden, or the axis faulted: the recording then ends FAULT_TAIL_S
    after the fault, and `fault` says which. The indices use the active samples from
    t_start seconds into the run on, up to the first sample that is not active.

    Every way out (the end, a refusal, an exception, SIGINT/SIGTERM raised as
    exits.Interrupted) leaves through exits.leave: stop, hold or deactivate (`on_exit`),
    release; `say` gets its line as soon as it is done.

    `writer` (an ehss_rt.telemetry_mcap.McapWriter factory: fields, meta -> writer): every
    sample goes to the file as it arrives and nothing is kept in memory; the indices are
    then accumulated as the samples pass (ehss_rt.host.running_indices).
    """
    t_wall = time.monotonic()
    hello = client.hello()
    fields = tuple(hello.get("telemetry_fields") or ())
    state_names = list(hello.get("state_names") or ())
    config = client.request("config")
    rate = float(rate_hz) if rate_hz else loop_rate(hello, config)
    if not tlm.wait_connected(3.0):
        raise ChannelError("timeout", "no telemetry from the service within 3 s")
    n_want = round(duration * rate)
    tally = _Tally(state_names, 1.0 / rate, t_start, writer is not None)
    rec = Recording(fields)
    notes: list[str] = []
    link_lost = False
    sink = None
    client.claim()
    try:
        st = client.status()
        if _state_is(st, "fault"):
            f = st.get("fault") or {}
            raise ChannelError("faulted", f"the axis is in fault ({f.get('code')}: "
                               f"{f.get('message')}); clear it with `ehss-host send reset`")
        client.request("select_controller", name=controller)
        # The trajectory runs a little longer than the recording, so that its end (where
        # the axis switches to holding the end point) never falls inside the record.
        # (with approach on the load too: an active axis away from the start is not refused)
        loaded = client.request("load_trajectory", spec=spec, duration=duration + 0.5,
                                approach=approach)
        if not _state_is(st, "active"):
            client.request("activate")
        # approach: a smooth move from where the axis is to the trajectory's start (else
        # a start farther than supervisor.start_tolerance_m is refused: trajectory_start);
        # the recording begins after it
        started = client.request("start", approach=True) if approach else client.request("start")
        rec.meta = {
            "ehss_rt_version": __version__, "protocol": hello.get("protocol"),
            "server": {k: hello.get(k) for k in ("server", "version", "curve")},
            "controller": controller, "reference": spec.get("name"),
            "spec": spec if spec.get("name") != "waypoints" else
            {k: v for k, v in spec.items() if k != "points"} | {"n_points": len(spec["points"])},
            "duration_s": duration, "rate_hz": rate, "start": started, "trajectory": loaded,
            "status_before": st, "config": config, "versions": _versions(),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **(meta or {}),
        }
        if writer is not None:
            sink = writer(fields, rec.meta)

            def tee(cols: dict[str, list[Any]]) -> None:
                sink.write(cols)
                tally(cols)

            rec.sink, rec.keep = tee, False
        else:
            rec.sink = tally
        # The loop applied `start` at the end of the period stamped t0; the trajectory
        # runs from the next sample on. Find that sample's seq in the stream.
        t0 = float(started.get("t0", -1.0)) + float(started.get("approach_s") or 0.0)
        seq0: int | None = None
        end_seq = 1 << 62
        deadline = time.monotonic() + float(started.get("approach_s") or 0.0) + duration + 5.0
        next_progress = 0.0
        tail = max(1, round(FAULT_TAIL_S * rate))
        last_rx = time.monotonic()
        while (tlm.next_seq or 0) < end_seq:
            now = time.monotonic()
            if now > deadline or now - last_rx > SILENT_S:
                notes.append(f"telemetry stopped before the run ended (none for "
                             f"{now - last_rx:.1f} s): the service is lost")
                link_lost = True
                break
            if client.claim_lost:
                notes.append("claim lost during the run (heartbeat failed)")
                link_lost = True
                break
            got = tlm.recv(0.1)
            if got is None or got[0] != "telemetry":
                continue
            last_rx = time.monotonic()
            cols = got[1]["cols"]
            if seq0 is None:
                after = [q for q, t in zip(cols["seq"], cols["t"], strict=True) if t > t0]
                if not after:
                    continue
                seq0 = after[0]
                end_seq = seq0 + n_want
                rec.meta["start_seq"] = seq0
            rec.add_batch(cols, seq0, end_seq)
            if tally.fault_seq is not None:
                end_seq = min(end_seq, tally.fault_seq + tail)
            if progress is not None and time.monotonic() >= next_progress:
                next_progress = time.monotonic() + 0.2
                progress(min(1.0, len(rec) / max(1, n_want)), rec)
        if progress is not None:
            progress(min(1.0, len(rec) / max(1, n_want)), rec)
    except BaseException as exc:
        left = exits.leave(client, on_exit, _why(exc))
        if say is not None:
            say(left["said"])
        if sink is not None:
            sink.close({"lost": rec.lost, "samples": len(rec), "notes": [left["said"]]})
        raise
    left = exits.leave(client, on_exit, "end of the run")
    if say is not None:
        say(left["said"])
    final = left_status(client)
    fault = None
    if tally.fault_seq is not None or _state_is(final, "fault"):
        fault = dict(final.get("fault") or {"code": "?", "message": "the telemetry shows state "
                                             "fault; the status has no fault (reset since?)"})
        if tally.end_t is not None:
            fault["t_run"] = round(tally.end_t, 6)
    elif tally.end_seq is not None:
        notes.append(f"the axis left the active state at t = {tally.end_t:.3f} s "
                     f"({tally.states()})")
    missing_tail = 0 if fault is not None else max(0, n_want - len(rec) - rec.lost)
    lost = rec.lost + missing_tail
    rec.lost = lost
    states = tally.states()
    indices = _indices(rec, tally, t_start, fault, notes)
    rec.meta.update(indices=indices, states=states, fault=fault, left=left)
    res = RunResult(rec, indices, lost, n_want, time.monotonic() - t_wall, notes, states,
                    fault, rate, left, link_lost)
    if sink is not None:
        sink.close({"lost": lost, "samples": len(rec), "indices": indices, "notes": notes,
                    "states": states, "fault": fault})
    return res


def _state_is(status: dict[str, Any], *names: str) -> bool:
    return str(status.get("state")) in names


def _why(exc: BaseException) -> str:
    if isinstance(exc, exits.Interrupted):
        return str(exc)
    if isinstance(exc, KeyboardInterrupt):
        return "SIGINT"
    if isinstance(exc, ChannelError):
        return f"{exc.code}"
    return type(exc).__name__


def left_status(client: Client) -> dict[str, Any]:
    """The status after leaving (empty when the service does not answer)."""
    try:
        return client.status()
    except ChannelError:
        return {}


def _window(tally: _Tally, t_start: float, fault: dict[str, Any] | None) -> dict[str, Any]:
    end = tally.end_t
    label = ("tracking window before the fault" if fault is not None else
             "tracking window (the axis left the active state)" if end is not None else
             "whole run")
    return {"label": label, "from_s": t_start, "to_s": end}


def _indices(rec: Recording, tally: _Tally, t_start: float, fault: dict[str, Any] | None,
             notes: list[str]) -> dict[str, Any] | None:
    """M_e, mu, sigma over the active samples from t_start up to the first that is not."""
    window = _window(tally, t_start, fault)
    if tally.running is not None:  # streamed: accumulated as the samples passed
        try:
            return tally.running.as_dict() | {"t_start_s": t_start, "window": window}
        except ValueError as exc:
            notes.append(f"indices: {exc}")
            return None
    if not len(rec):
        return None
    import numpy as np

    from ehss_rt.indices import tracking_indices

    t = rec.array("t") - (tally.t_off or 0.0)
    x, ref, u = rec.array("x"), rec.array("ref"), rec.array("u")
    keep = np.ones(len(t), dtype=bool)
    if tally.end_seq is not None:
        keep = rec.array("seq") < tally.end_seq
    t, x, ref, u = t[keep], x[keep], ref[keep], u[keep]
    bad = ~np.isfinite(x - ref)
    if bad.any():  # not a divergence of the law: name the signal and the time
        i = int(np.argmax(bad))
        what = "x (the measured position)" if not math.isfinite(x[i]) else "ref"
        notes.append(f"indices: {what} is not finite at t = {t[i]:.4f} s; indices up to it")
        t, x, ref, u = t[:i], x[:i], ref[:i], u[:i]
        window["to_s"] = float(t[-1]) if len(t) else t_start
    try:
        idx = tracking_indices(t, x, ref, u, t_start=t_start)
    except ValueError as exc:
        notes.append(f"indices: {exc} ({window['label']})")
        return None
    indices: dict[str, Any] = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                               for k, v in idx.as_dict().items()}
    indices["t_start_s"] = t_start
    indices["Me_full_mm"] = tracking_indices(t, x, ref).Me_mm
    indices["window"] = window
    return indices


def _versions() -> dict[str, str]:
    import platform

    import msgpack
    import numpy
    import pydantic
    import zmq

    return {"ehss_rt": __version__, "python": platform.python_version(),
            "numpy": numpy.__version__, "pyzmq": zmq.__version__, "libzmq": zmq.zmq_version(),
            "pydantic": pydantic.VERSION, "msgpack": ".".join(map(str, msgpack.version))}


def progress_bar(width: int = 30) -> Progress:
    """A plain-text progress bar on stderr (redrawn in place on a terminal)."""
    tty = sys.stderr.isatty()
    last = [-1]

    def show(frac: float, rec: Recording) -> None:
        pct = int(frac * 100)
        if not tty and pct // 10 == last[0] // 10 and pct < 100:
            return  # in a log: one line per 10 %
        last[0] = pct
        e = rec.cols.get("e") or [0.0]
        bar = "#" * int(frac * width)
        line = (f"[{bar:<{width}}] {pct:3d}%  {len(rec)} samples  lost {rec.lost}  "
                f"e {e[-1] * 1e3:+.3f} mm")
        sys.stderr.write(("\r" + line) if tty else (line + "\n"))
        if tty and frac >= 1.0:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show
