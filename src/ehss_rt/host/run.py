"""One recorded run through the service, as `ehss-host run` does it (usable as a library):

claim -> select controller -> load trajectory -> activate -> start -> record every sample
for `duration` seconds -> stop -> deactivate -> release, then the paper's indices
(M_e, mu, sigma) from the recorded telemetry.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ehss_rt import __version__
from ehss_rt.channel.client import ChannelError, Client, Telemetry
from ehss_rt.host.recording import Recording

Progress = Callable[[float, Recording], None]


@dataclass
class RunResult:
    recording: Recording
    indices: dict[str, Any] | None
    lost: int
    expected: int
    wall_s: float
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {"samples": len(self.recording), "expected": self.expected, "lost": self.lost,
                "gaps": self.recording.gaps(), "wall_s": round(self.wall_s, 3),
                "indices": self.indices, "notes": self.notes}


def _state_is(status: dict[str, Any], *names: str) -> bool:
    return str(status.get("state")) in names


def run_trajectory(client: Client, tlm: Telemetry, spec: dict[str, Any], controller: str,
                   duration: float, *, rate_hz: float = 1000.0, t_start: float = 0.0,
                   progress: Progress | None = None,
                   meta: dict[str, Any] | None = None, approach: bool = False,
                   writer: Any = None) -> RunResult:
    """Run `spec` with `controller` for `duration` s and record every telemetry sample.

    The recording starts at the sample in which the loop applied `start` (the service
    reports its sequence number) and holds exactly duration * rate_hz samples unless some
    were lost, which is counted, never hidden. The indices use the samples from t_start
    seconds into the run on (0: all of them), as `ehss-rt simulate --t-start` does.

    `writer` (an ehss_rt.telemetry_mcap.McapWriter factory: fields, meta -> writer): every
    sample goes to the file as it arrives and nothing is kept in memory; the indices are
    then accumulated as the samples pass (ehss_rt.host.running_indices).
    """
    t_wall = time.monotonic()
    hello = client.hello()
    fields = tuple(hello.get("telemetry_fields") or ())
    if not tlm.wait_connected(3.0):
        raise ChannelError("timeout", "no telemetry from the service within 3 s")
    config = client.request("config")
    client.claim()
    notes: list[str] = []
    try:
        st = client.status()
        if _state_is(st, "fault"):
            raise ChannelError("fault", f"the axis is in fault ({st.get('fault')}); "
                               "reset it first (`ehss-host reset`)")
        client.request("select_controller", name=controller)
        # The trajectory runs a little longer than the recording, so that its end (where
        # the axis switches to holding the end point) never falls inside the record.
        loaded = client.request("load_trajectory", spec=spec, duration=duration + 0.5)
        if not _state_is(st, "active"):
            client.request("activate")
        # approach: a smooth move from where the axis is to the trajectory's start (else
        # a start farther than supervisor.start_tolerance_m is refused: trajectory_start);
        # the recording begins after it
        started = client.request("start", approach=True) if approach else client.request("start")
        n_want = round(duration * rate_hz)
        rec = Recording(fields, meta={
            "ehss_rt_version": __version__, "protocol": hello.get("protocol"),
            "server": {k: hello.get(k) for k in ("server", "version", "curve")},
            "controller": controller, "reference": spec.get("name"),
            "spec": spec if spec.get("name") != "waypoints" else
            {k: v for k, v in spec.items() if k != "points"} | {"n_points": len(spec["points"])},
            "duration_s": duration, "start": started, "trajectory": loaded,
            "status_before": st, "config": config, "versions": _versions(),
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **(meta or {}),
        })
        sink = running = None
        if writer is not None:
            from ehss_rt.host.running_indices import RunningIndices

            sink, running = writer(fields, rec.meta), RunningIndices(t_start)
            t_first: list[float] = []

            def tee(cols: dict[str, list[Any]]) -> None:
                sink.write(cols)
                if not t_first:
                    t_first.append(cols["t"][0] - 1.0 / rate_hz)
                t_off = t_first[0]
                for tt, xx, rr, uu in zip(cols["t"], cols["x"], cols["ref"], cols["u"],
                                          strict=True):
                    running.add(tt - t_off, xx, rr, uu)

            rec.sink, rec.keep = tee, False
        # The loop applied `start` at the end of the period stamped t0; the trajectory
        # runs from the next sample on. Find that sample's seq in the stream.
        t0 = float(started.get("t0", -1.0)) + float(started.get("approach_s") or 0.0)
        seq0: int | None = None
        end_seq = 1 << 62
        deadline = time.monotonic() + duration + 5.0
        next_progress = 0.0
        while (tlm.next_seq or 0) < end_seq:
            if time.monotonic() > deadline:
                notes.append("telemetry stopped before the run ended")
                break
            if client.claim_lost:
                notes.append("claim lost during the run (heartbeat failed)")
                break
            got = tlm.recv(0.1)
            if got is None or got[0] != "telemetry":
                continue
            cols = got[1]["cols"]
            if seq0 is None:
                after = [q for q, t in zip(cols["seq"], cols["t"], strict=True) if t > t0]
                if not after:
                    continue
                seq0 = after[0]
                end_seq = seq0 + n_want
                rec.meta["start_seq"] = seq0
            rec.add_batch(cols, seq0, end_seq)
            if progress is not None and time.monotonic() >= next_progress:
                next_progress = time.monotonic() + 0.2
                progress(min(1.0, len(rec) / max(1, n_want)), rec)
        if progress is not None:
            progress(min(1.0, len(rec) / max(1, n_want)), rec)
        client.request("stop")
        client.request("deactivate")
    finally:
        try:
            client.release()
        except ChannelError as exc:
            notes.append(f"release: {exc}")
    missing_tail = max(0, n_want - len(rec) - rec.lost)
    lost = rec.lost + missing_tail
    rec.lost = lost
    indices = None
    if running is not None and sink is not None:
        try:
            indices = running.as_dict() | {"t_start_s": t_start}
        except ValueError as exc:
            notes.append(f"indices: {exc}")
        rec.meta["indices"] = indices
        sink.close({"lost": lost, "samples": len(rec), "indices": indices, "notes": notes})
        return RunResult(rec, indices, lost, n_want, time.monotonic() - t_wall, notes)
    if len(rec):
        from ehss_rt.indices import tracking_indices

        t = rec.array("t")
        t = t - (t[0] - 1.0 / rate_hz)  # run time: the first sample is one period in
        try:
            idx = tracking_indices(t, rec.array("x"), rec.array("ref"), rec.array("u"),
                                   t_start=t_start)
            indices = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                       for k, v in idx.as_dict().items()}
            indices["t_start_s"] = t_start
            indices["Me_full_mm"] = tracking_indices(t, rec.array("x"), rec.array("ref")).Me_mm
        except ValueError as exc:
            notes.append(f"indices: {exc}")
    rec.meta["indices"] = indices
    return RunResult(rec, indices, lost, n_want, time.monotonic() - t_wall, notes)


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
