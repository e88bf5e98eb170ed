"""`ehss-rt bench channel --seconds N --json`: does the host link cost the loop anything?

One run, one service (real-time loop at 1 kHz on the simulated rig, tracking the paper's
multi-sine), one ChannelServer, and interleaved cycles of three windows each, so the drift
of a noisy machine hits all three alike:

  idle     no request and no subscription (the telemetry thread still batches and
           publishes every 10 ms, as it always does)
  traffic  another process subscribes to full-rate telemetry and, holding the claim,
           sends requests (--ops in turn: status and heartbeat by default; set_gains is
           one the loop applies at a period boundary) at --command-hz, timing each
           round trip
  flood    the same, plus a third process throwing malformed messages (bad msgpack,
           unknown types, wrong version, NaN, missing fields, commands without the claim)
           at --flood-hz, reading every error reply

Clients live in other processes, as a host PC would. Lateness per window comes from the
telemetry ring's `lateness_us` column (exact, per period). Telemetry loss is counted per
subscribed segment from the sequence numbers, up to the last sample the server published.
Where a round trip goes: the server keeps each request's stage times (received, parsed,
queued and applied by the loop, answered, sent; perf_counter, one clock for all processes
here) and `command_stages_ms` gives per op the median of each stage, over all round trips
and over the slowest 1 %, with the phase in the loop period the request was sent at. A
request waits for the host link's thread through the loop's quiet window (channel/phase.py,
up to spin + guard + post = 450 us), and one the loop applies then waits for the next
period's end (up to one period): its round trip is bounded by about a period plus the
quiet window plus two socket hops.
Targets: 0 samples lost, command round trip p99 <= 1.5 ms, lateness p99 under traffic
and under the flood <= 1.2 x idle.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing as mp
import os
import random
import sys
import time
from typing import Any

import numpy as np

PH_WAIT, PH_TRAFFIC, PH_FLOOD, PH_DONE = 0, 1, 2, 3
# the commander's requests: read-outs, the claim's heartbeat, one the loop applies
OPS = ("status", "heartbeat", "set_gains")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--command-hz", type=float, default=200.0, help="commander request rate")
    p.add_argument("--flood-hz", type=float, default=5000.0,
                   help="malformed messages per second offered (0 = as fast as answered)")
    p.add_argument("--controller", default="proposed", help="controller the loop runs")
    p.add_argument("--ops", default="status,heartbeat",
                   help="the commander's requests, in turn (of: " + ", ".join(OPS) + ")")
    p.add_argument("--sched-fifo", type=int, default=None,
                   help="SCHED_FIFO priority for the loop thread (default: the config's)")


def _pcts(a: Any, qs: tuple[float, ...] = (50, 99, 99.9)) -> dict[str, float]:
    arr = np.asarray(a, dtype=float)
    if arr.size == 0:
        return {"n": 0}
    out = {f"p{q:g}".replace(".", ""): round(float(np.percentile(arr, q)), 1) for q in qs}
    out["max"] = round(float(arr.max()), 1)
    out["n"] = int(arr.size)
    return out


# ------------------------------------------------------------------ client processes


def _traffic_worker(cmd_ep: str, tlm_ep: str, phase: Any, target: Any, hz: float,
                    ops: list[str], out: Any) -> None:
    """A full-rate subscriber (thread) and a commander timing its round trips, active in
    the traffic and flood phases, silent (unsubscribed, claim released) in idle ones."""
    import threading

    import zmq

    from ehss_rt.channel.client import ChannelError, Client, Telemetry

    tlm = Telemetry(tlm_ep, health=False)
    tlm.sock.setsockopt(zmq.UNSUBSCRIBE, b"telemetry")  # idle until the first segment
    acc: dict[str, Any] = {"received": 0, "lost": 0, "expected": 0, "segments": 0,
                           "detail": []}

    def sub() -> None:
        on = False
        first: int | None = None
        while True:
            ph = phase.value
            if not on and ph in (PH_TRAFFIC, PH_FLOOD):
                tlm.sock.setsockopt(zmq.SUBSCRIBE, b"telemetry")
                tlm.next_seq, tlm.received, tlm.lost, first, on = None, 0, 0, None, True
            elif on and ph not in (PH_TRAFFIC, PH_FLOOD):
                tgt = target.value  # newest seq published when the segment ended
                end = time.monotonic() + 2.0
                while (tlm.next_seq or 0) < tgt and time.monotonic() < end:
                    tlm.recv(0.05)
                tlm.sock.setsockopt(zmq.UNSUBSCRIBE, b"telemetry")
                if first is not None:
                    acc["detail"].append({"first": first, "target": tgt, "next": tlm.next_seq,
                                          "gaps": tlm.lost, "received": tlm.received})
                    acc["received"] += tlm.received
                    acc["lost"] += tlm.lost + max(0, tgt - (tlm.next_seq or tgt))
                    acc["expected"] += tgt - first
                    acc["segments"] += 1
                on = False
                if ph == PH_DONE:
                    return
            if on:
                got = tlm.recv(0.01)
                if got is not None and first is None:
                    first = int(got[1]["seq0"])
            elif ph == PH_DONE:
                return
            else:
                # Unsubscribed: batches still queued from before are dropped by the SUB
                # filter only when read, so read them now (else they would match again
                # after the next SUBSCRIBE and look like the start of the next segment).
                while tlm.sock.poll(0):
                    tlm.sock.recv_multipart()
                time.sleep(0.002)

    th = threading.Thread(target=sub, daemon=True)
    th.start()
    c = Client(cmd_ep, name="bench-commander", timeout=1.0)
    c.hello()
    pid = c.request("config")["controller"]["pid"]
    bodies = {"status": {}, "heartbeat": {},
              # a command the loop applies at a period boundary, changing nothing in
              # effect: the idle PID law's own gain, sent back
              "set_gains": {"controller": "pid", "gains": {"kp": pid["kp"]}}}
    rtt: dict[int, list[float]] = {PH_TRAFFIC: [], PH_FLOOD: []}
    trips: list[tuple[int, str, int, float, float]] = []  # phase, op, id, sent, replied
    errors: dict[str, int] = {}
    claimed = False
    period = 1.0 / hz
    nxt = time.perf_counter()
    i = 0
    while True:
        ph = phase.value
        if ph not in rtt:
            if claimed:
                with contextlib.suppress(ChannelError):
                    c.release()
                claimed = False
            if ph == PH_DONE:
                break
            time.sleep(0.002)
            nxt = time.perf_counter()
            continue
        if not claimed:
            c.claim(heartbeat=False)  # the commands below keep the claim alive
            claimed = True
        op = ops[i % len(ops)]
        i += 1
        t0 = time.perf_counter()
        try:
            reply = c.call({"type": op, **bodies[op]})
            t1 = time.perf_counter()
            if reply.get("type") == "ok":
                rtt[ph].append((t1 - t0) * 1e3)
                trips.append((ph, op, int(reply["id"]), t0, t1))
            else:
                code = str(reply.get("code"))
                errors[code] = errors.get(code, 0) + 1
        except ChannelError as exc:
            errors[exc.code] = errors.get(exc.code, 0) + 1
        nxt += period
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
        else:
            nxt = time.perf_counter()
    th.join(5.0)
    out.put({"rtt_ms": {str(k): v for k, v in rtt.items()}, "trips": trips, "errors": errors,
             **acc})
    c.close()
    tlm.close()


def _bad_payloads() -> list[bytes]:
    import math

    from ehss_rt.channel.codec import encode

    rnd = random.Random(5)
    out = [bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 64))) for _ in range(20)]
    out += [
        encode([1, 2]),
        encode({"v": 1, "id": 1, "type": "warp"}),
        encode({"v": 7, "id": 1, "type": "status"}),
        encode({"v": 1, "id": 1, "type": "set_gains", "controller": "pid",
                "gains": {"kp": math.nan}}),
        encode({"v": 1, "id": 1, "type": "select_controller"}),
        encode({"v": 1, "id": 1, "type": "activate"}),  # without the claim
        encode({"v": 1, "id": 1, "type": "stream_setpoints", "points": [[0, math.inf]]}),
        encode({"v": 1, "type": "status"}),
    ]
    return out


def _flood_worker(cmd_ep: str, phase: Any, hz: float, out: Any) -> None:
    import zmq

    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.linger = 0
    s.connect(cmd_ep)
    pool = _bad_payloads()
    sent = replies = 0
    active_s = 0.0
    window = 32
    while phase.value != PH_DONE:
        if phase.value != PH_FLOOD:
            while s.poll(0):
                s.recv()
                replies += 1
            time.sleep(0.002)
            continue
        t_start = time.perf_counter()
        n0 = sent
        while phase.value == PH_FLOOD:
            due = hz <= 0 or (sent - n0) < (time.perf_counter() - t_start) * hz
            if sent - replies < window and due:
                s.send(pool[sent % len(pool)])
                sent += 1
            while s.poll(0 if sent - replies < window else 5):
                s.recv()
                replies += 1
            if not due:
                time.sleep(0.0005)
        active_s += time.perf_counter() - t_start
    end = time.monotonic() + 2.0
    while replies < sent and time.monotonic() < end:
        if s.poll(50):
            s.recv()
            replies += 1
    out.put({"sent": sent, "replies": replies, "rate_hz": round(sent / max(1e-9, active_s), 1)})
    s.close()
    ctx.term()


# ------------------------------------------------------------------ the run


def run(args: argparse.Namespace) -> int:
    from ehss_rt.channel.server import ChannelServer
    from ehss_rt.config import load_config
    from ehss_rt.controllers import REGISTRY
    from ehss_rt.service import Service

    ops = [o.strip() for o in args.ops.split(",") if o.strip()]
    bad = [o for o in ops if o not in OPS]
    if bad or not ops:
        print(f"bench channel: --ops {args.ops!r}: each of {', '.join(OPS)}",
              file=sys.stderr)
        return 2
    base = load_config(args.config)
    ctrl = args.controller if args.controller in REGISTRY else base.controller.name
    cfg = base.model_copy(update={
        "channel": base.channel.model_copy(update={"command_port": 0, "telemetry_port": 0}),
        "controller": base.controller.model_copy(update={"name": ctrl}),
    })
    if args.sched_fifo is not None:
        cfg = cfg.model_copy(update={
            "loop": cfg.loop.model_copy(update={"sched_fifo": args.sched_fifo})})
    svc = Service(cfg)
    svc.start()
    srv = ChannelServer(svc, cfg.channel)
    srv.trace_stages()
    srv.start()
    svc.call("activate")
    svc.call("load_trajectory", {"spec": {"name": "sim-multisine", "params": {}}})
    svc.call("start")

    mpx = mp.get_context("spawn")  # never fork a process with a running loop thread
    phase = mpx.Value("i", PH_WAIT)
    target = mpx.Value("q", 0)
    q_t, q_f = mpx.Queue(), mpx.Queue()
    cycles = max(2, int(args.seconds // 3))
    seg = args.seconds / (3 * cycles)
    ring = svc.telemetry
    marks: dict[str, list[tuple[int, int]]] = {"idle": [], "traffic": [], "flood": []}
    notes: list[str] = []

    def window(name: str, seconds: float) -> None:
        a = ring.head
        time.sleep(seconds)
        marks[name].append((a, ring.head))

    wt = mpx.Process(target=_traffic_worker, args=(srv.command_endpoint, srv.telemetry_endpoint,
                                                   phase, target, args.command_hz,
                                                   ops, q_t),
                     daemon=True)
    wf = mpx.Process(target=_flood_worker, args=(srv.command_endpoint, phase, args.flood_hz,
                                                 q_f), daemon=True)
    wt.start()
    wf.start()
    time.sleep(2.5)  # spawn and imports finish outside the measured windows
    for _ in range(cycles):
        window("idle", seg)
        phase.value = PH_TRAFFIC
        time.sleep(0.3)  # subscribe, claim, PUB/SUB join: outside the window
        window("traffic", seg)
        phase.value = PH_FLOOD
        time.sleep(0.1)
        window("flood", seg)
        time.sleep(0.03)
        target.value = srv.last_published_seq + 1  # the subscriber must get all below this
        phase.value = PH_WAIT
        time.sleep(0.6)  # drain, unsubscribe, release: outside the windows
    phase.value = PH_DONE
    res_t = q_t.get(timeout=30)
    res_f = q_f.get(timeout=30)
    wt.join(5)
    wf.join(5)
    counters = srv.counters.snapshot()
    health = svc.health()
    srv.stop()
    svc.stop()

    by_op, stages = _stage_breakdown(res_t["trips"], list(srv.stages or ()), cfg.loop.period)
    lat: dict[str, Any] = {}
    for name, spans in marks.items():
        vals: list[float] = []
        for a, b in spans:
            cols, _ = ring.read(a, b - a)
            if len(cols["seq"]) < b - a:
                notes.append(f"{name}: {b - a - len(cols['seq'])} samples overwritten in ring")
            vals += cols["lateness_us"]
        lat[name] = _pcts(vals)
    idle_p99 = max(1e-9, lat["idle"]["p99"])
    rtt_t = res_t["rtt_ms"][str(PH_TRAFFIC)]
    rtt_f = res_t["rtt_ms"][str(PH_FLOOD)]
    ratio_traffic = lat["traffic"]["p99"] / idle_p99
    ratio_flood = lat["flood"]["p99"] / idle_p99
    rtt_p99 = float(np.percentile(rtt_t, 99)) if rtt_t else float("inf")
    out = {
        "seconds": args.seconds,
        "cycles": cycles,
        "window_s": round(seg, 3),
        "controller": ctrl,
        "rate_hz": cfg.loop.rate_hz,
        "lateness_us": lat,
        "lateness_p99_ratio": {"traffic": round(ratio_traffic, 3), "flood": round(ratio_flood, 3)},
        "command_rtt_ms": {"traffic": _pcts(rtt_t, (50, 99)), "flood": _pcts(rtt_f, (50, 99))},
        "command_rtt_by_op_ms": by_op,
        "command_stages_ms": stages,
        "command_errors": res_t["errors"],
        "telemetry": {"sent": res_t["expected"], "received": res_t["received"],
                      "lost": res_t["lost"], "subscribed_segments": res_t["segments"],
                      "segments": res_t["detail"],
                      "server_dropped": counters["telemetry_server_dropped"]},
        "flood": {**res_f, "max_requests_per_s": cfg.channel.max_requests_per_s,
                  "rejected_by_server": counters["rejected"],
                  "rejected_by_code": counters["rejected_by_code"]},
        "loop": {"overruns": health["overruns"], "faults": health["faults"],
                 "late_over_1ms": health["loop"]["late_over_1ms"], "rt": health["loop"]["rt"]},
        "targets": {
            "telemetry_lost_0": res_t["lost"] == 0 and res_t["expected"] > 0,
            "command_p99_le_1.5ms": rtt_p99 <= 1.5,
            "lateness_traffic_le_1.2x_idle": ratio_traffic <= 1.2,
            "lateness_flood_le_1.2x_idle": ratio_flood <= 1.2,
        },
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0],
                    "loadavg": [round(x, 2) for x in os.getloadavg()]},
        "notes": notes,
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0


# ------------------------------------------------------------------ where a round trip goes

# consecutive stamps of one round trip and the stage between each pair; a read-out is
# answered on the server's thread (no queued/applied)
_STAGES = (("sent_c", "recv", "to_server"), ("recv", "parsed", "validate"),
           ("parsed", "queued", "to_queue"), ("queued", "applied", "wait_period"),
           ("applied", "answered", "back_from_loop"), ("parsed", "answered", "handle"),
           ("answered", "sent", "encode"), ("sent", "replied_c", "to_client"))


def _stage_breakdown(trips: list[Any], stages: list[dict[str, Any]], period: float
                     ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Per op, in the traffic windows: the round trip's percentiles, and for all of them
    and for the slowest 1 % the median of each stage [ms], the server thread's sleep
    through a quiet window just before it read the request (mean, and the share of
    requests that met one), and where in the loop's period they were sent (phase [us]
    after the deadline the server saw at receipt)."""
    server = {(st["id"]): st for st in stages if st.get("client") == "bench-commander"}
    rows: dict[str, list[dict[str, float]]] = {}
    for ph, op, rid, t0, t1 in trips:
        st = server.get(rid)
        if ph != PH_TRAFFIC:  # the windows the headline command_rtt_ms.traffic is of
            continue
        if st is None or st.get("type") != op:
            continue
        row = {"sent_c": t0, "replied_c": t1, **{k: v for k, v in st.items()
                                                  if isinstance(v, float)}}
        rows.setdefault(op, []).append(row)
    by_op: dict[str, Any] = {}
    out: dict[str, Any] = {}
    for op, rs in rows.items():
        rt = np.array([(r["replied_c"] - r["sent_c"]) * 1e3 for r in rs])
        by_op[op] = _pcts(rt, (50, 99))
        cut = float(np.percentile(rt, 99))
        part: dict[str, Any] = {}
        for name, sel in (("all", rt >= 0.0), ("slowest_1pct", rt >= cut)):
            pick = [r for r, keep in zip(rs, sel, strict=True) if keep]
            med: dict[str, float] = {"n": len(pick)}
            for a, b, stage in _STAGES:
                vals = [(r[b] - r[a]) * 1e3 for r in pick if r.get(a, 0.0) and r.get(b, 0.0)]
                if vals and not (stage == "handle" and "queued" in pick[0]):
                    med[stage] = round(float(np.median(vals)), 3)
            # part of to_server: the server's thread sleeping through the quiet window
            qw = [r.get("quiet_wait", 0.0) * 1e3 for r in pick]
            med["quiet_wait_mean"] = round(float(np.mean(qw)), 3)
            # a call that found no window to sleep through still takes a few us
            med["quiet_wait_share"] = round(float(np.mean([q > 0.02 for q in qw])), 3)
            ph = [((r["sent_c"] - r["deadline"]) % period) * 1e6 for r in pick
                  if r.get("deadline", math.nan) == r.get("deadline", math.nan)]
            if ph:
                med["send_phase_us_p50"] = round(float(np.median(ph)), 1)
                med["send_phase_us_min"] = round(float(np.min(ph)), 1)
                med["send_phase_us_max"] = round(float(np.max(ph)), 1)
            part[name] = med
        out[op] = part
    return by_op, out
