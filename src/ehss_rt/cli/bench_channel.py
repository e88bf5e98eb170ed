"""`ehss-rt bench channel --seconds N --json`: does the host link cost the loop anything?

One run, one service (real-time loop at 1 kHz on the simulated rig, tracking the paper's
multi-sine), one ChannelServer, in four phases of N/4 seconds each:

  idle1    no client connected (the telemetry thread still batches and publishes)
  traffic  another process subscribes to full-rate telemetry and, holding the claim,
           sends commands (status, heartbeat) at --command-hz, timing each round trip
  flood    the same, plus a third process throwing malformed messages (bad msgpack,
           unknown types, wrong version, NaN, missing fields, commands without the claim)
           at --flood-hz
  idle2    clients gone again (brackets the drift of a noisy machine)

Clients live in other processes, as a host PC would: their Python does not compete with
the loop for this process's GIL. Lateness per phase comes from the telemetry ring's
`lateness_us` column (exact per period). Targets: 0 telemetry samples lost, command
round-trip p99 <= 2 ms, lateness p99 under traffic and flood <= 1.2 x idle.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing as mp
import os
import random
import sys
import time
from typing import Any

import numpy as np

PH_WAIT, PH_TRAFFIC, PH_FLOOD, PH_DONE = 0, 1, 2, 3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--command-hz", type=float, default=200.0, help="commander request rate")
    p.add_argument("--flood-hz", type=float, default=5000.0,
                   help="malformed messages per second in the flood (0 = as fast as answered)")
    p.add_argument("--controller", default="proposed", help="controller the loop runs")


def _pcts(a: Any, qs: tuple[float, ...] = (50, 99, 99.9)) -> dict[str, float]:
    arr = np.asarray(a, dtype=float)
    if arr.size == 0:
        return {"n": 0}
    out = {f"p{q:g}".replace(".", ""): round(float(np.percentile(arr, q)), 1) for q in qs}
    out["max"] = round(float(arr.max()), 1)
    out["n"] = int(arr.size)
    return out


# ------------------------------------------------------------------ client processes


def _traffic_worker(cmd_ep: str, tlm_ep: str, phase: Any, hz: float, out: Any) -> None:
    """Full-rate subscriber (a thread) + a commander timing its round trips per phase."""
    import threading

    from ehss_rt.channel.client import ChannelError, Client, Telemetry

    tlm = Telemetry(tlm_ep, health=True)
    stop = threading.Event()
    first_seq: list[int] = []

    def sub() -> None:
        while not stop.is_set():
            got = tlm.recv(0.05)
            if got is not None and got[0] == "telemetry" and not first_seq:
                first_seq.append(int(got[1]["seq0"]))
        # drain what is still queued
        while tlm.recv(0.2) is not None:
            pass

    th = threading.Thread(target=sub, daemon=True)
    th.start()
    c = Client(cmd_ep, name="bench-commander", timeout=1.0)
    rtt: dict[int, list[float]] = {PH_TRAFFIC: [], PH_FLOOD: []}
    errors: dict[str, int] = {}
    c.hello()
    c.claim(heartbeat=False)  # the commands below keep the claim alive
    period = 1.0 / hz
    nxt = time.perf_counter()
    i = 0
    while phase.value != PH_DONE:
        ph = phase.value
        if ph not in rtt:
            time.sleep(0.005)
            nxt = time.perf_counter()
            continue
        op = "heartbeat" if i % 2 else "status"
        i += 1
        t0 = time.perf_counter()
        try:
            c.request(op)
            rtt[ph].append((time.perf_counter() - t0) * 1e3)
        except ChannelError as exc:
            errors[exc.code] = errors.get(exc.code, 0) + 1
        nxt += period
        d = nxt - time.perf_counter()
        if d > 0:
            time.sleep(d)
        else:
            nxt = time.perf_counter()
    with contextlib.suppress(ChannelError):
        c.release()
    time.sleep(0.3)  # let the last batches arrive
    stop.set()
    th.join(2.0)
    out.put({"rtt_ms": {str(k): v for k, v in rtt.items()}, "errors": errors,
             "received": tlm.received, "lost_gaps": tlm.lost, "messages": tlm.messages,
             "first_seq": first_seq[0] if first_seq else None, "last_seq": tlm.next_seq})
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
    window = 32
    while phase.value < PH_FLOOD:
        time.sleep(0.005)
    t_start = time.perf_counter()
    while phase.value == PH_FLOOD:
        if sent - replies < window and (hz <= 0 or sent < (time.perf_counter() - t_start) * hz):
            s.send(pool[sent % len(pool)])
            sent += 1
        while s.poll(0 if sent - replies < window else 5):
            s.recv()
            replies += 1
        if hz > 0 and sent >= (time.perf_counter() - t_start) * hz:
            time.sleep(0.0005)
    end = time.monotonic() + 1.0
    while replies < sent and time.monotonic() < end:
        if s.poll(50):
            s.recv()
            replies += 1
    out.put({"sent": sent, "replies": replies,
             "rate_hz": round(sent / max(1e-9, time.perf_counter() - t_start), 1)})
    s.close()
    ctx.term()


# ------------------------------------------------------------------ the run


def run(args: argparse.Namespace) -> int:
    from ehss_rt.channel.server import ChannelServer
    from ehss_rt.config import load_config
    from ehss_rt.controllers import REGISTRY
    from ehss_rt.service import Service

    base = load_config(args.config)
    ctrl = args.controller if args.controller in REGISTRY else base.controller.name
    cfg = base.model_copy(update={
        "channel": base.channel.model_copy(update={"command_port": 0, "telemetry_port": 0}),
        "controller": base.controller.model_copy(update={"name": ctrl}),
    })
    svc = Service(cfg)
    svc.start()
    srv = ChannelServer(svc, cfg.channel)
    srv.start()
    svc.call("activate")
    svc.call("load_trajectory", {"spec": {"name": "sim-multisine", "params": {}}})
    svc.call("start")
    mpx = mp.get_context("spawn")  # never fork a process with a running loop thread
    phase = mpx.Value("i", PH_WAIT)
    q_t, q_f = mpx.Queue(), mpx.Queue()
    quarter = max(0.5, args.seconds / 4.0)
    ring = svc.telemetry
    marks: dict[str, tuple[int, int]] = {}
    notes: list[str] = []

    def phase_window(name: str, seconds: float) -> None:
        a = ring.head
        time.sleep(seconds)
        marks[name] = (a, ring.head)

    # Workers are spawned (and import) before the idle phase, but connect only when
    # told to, so idle1 has no client at all.
    wt = mpx.Process(target=_traffic_worker_gate,
                     args=(srv.command_endpoint, srv.telemetry_endpoint, phase,
                           args.command_hz, q_t), daemon=True)
    wf = mpx.Process(target=_flood_worker_gate, args=(srv.command_endpoint, phase,
                                                       args.flood_hz, q_f), daemon=True)
    wt.start()
    wf.start()
    time.sleep(2.0)  # spawn + imports finish outside the measured phases
    phase_window("idle1", quarter)
    phase.value = PH_TRAFFIC
    time.sleep(0.5)  # connect, claim and the PUB/SUB join settle outside the window
    phase_window("traffic", quarter)
    phase.value = PH_FLOOD
    time.sleep(0.2)
    phase_window("flood", quarter)
    phase.value = PH_DONE
    res_t = q_t.get(timeout=30)
    res_f = q_f.get(timeout=30)
    wt.join(5)
    wf.join(5)
    time.sleep(0.5)
    phase_window("idle2", quarter)
    last_pub = srv.last_published_seq
    counters = srv.counters.snapshot()
    health = svc.health()
    srv.stop()
    svc.stop()

    lat: dict[str, Any] = {}
    for name, (a, b) in marks.items():
        cols, _ = ring.read(a, b - a)
        if len(cols["seq"]) < b - a:
            notes.append(f"{name}: ring overwrote {b - a - len(cols['seq'])} samples (phase > "
                         f"{ring.capacity} periods); percentiles use the rest")
        lat[name] = _pcts(cols["lateness_us"])
    idle_ref = (lat["idle1"]["p99"] + lat["idle2"]["p99"]) / 2.0
    rtt_t = res_t["rtt_ms"][str(PH_TRAFFIC)]
    rtt_f = res_t["rtt_ms"][str(PH_FLOOD)]
    first, last = res_t["first_seq"], res_t["last_seq"]
    lost_tail = max(0, last_pub + 1 - (last or 0)) if last is not None else None
    lost = res_t["lost_gaps"] + (lost_tail or 0)
    expected = (last_pub + 1 - first) if first is not None else 0
    ratio_traffic = lat["traffic"]["p99"] / max(1e-9, idle_ref)
    ratio_flood = lat["flood"]["p99"] / max(1e-9, idle_ref)
    out = {
        "seconds": args.seconds,
        "phase_s": quarter,
        "controller": ctrl,
        "rate_hz": cfg.loop.rate_hz,
        "lateness_us": lat,
        "lateness_p99_idle_us": round(idle_ref, 1),
        "lateness_p99_ratio": {"traffic": round(ratio_traffic, 3), "flood": round(ratio_flood, 3)},
        "command_rtt_ms": {"traffic": _pcts(rtt_t, (50, 99)), "flood": _pcts(rtt_f, (50, 99))},
        "command_errors": res_t["errors"],
        "telemetry": {"sent": expected, "received": res_t["received"], "lost": lost,
                      "messages_received": res_t["messages"],
                      "server_dropped": counters["telemetry_server_dropped"]},
        "flood": {**res_f, "rejected_by_server": counters["rejected"],
                  "rejected_by_code": counters["rejected_by_code"]},
        "loop": {"overruns": health["overruns"], "faults": health["faults"],
                 "late_over_1ms": health["loop"]["late_over_1ms"], "rt": health["loop"]["rt"]},
        "targets": {
            "telemetry_lost_0": lost == 0,
            "command_p99_le_2ms": bool(rtt_t) and float(np.percentile(rtt_t, 99)) <= 2.0,
            "lateness_traffic_le_1.2x_idle": ratio_traffic <= 1.2,
            "lateness_flood_le_1.2x_idle": ratio_flood <= 1.2,
        },
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
        "notes": notes,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=2))
    return 0


def _traffic_worker_gate(cmd_ep: str, tlm_ep: str, phase: Any, hz: float, out: Any) -> None:
    while phase.value < PH_TRAFFIC:
        time.sleep(0.005)
    _traffic_worker(cmd_ep, tlm_ep, phase, hz, out)


def _flood_worker_gate(cmd_ep: str, phase: Any, hz: float, out: Any) -> None:
    while phase.value < PH_FLOOD:
        time.sleep(0.005)
    _flood_worker(cmd_ep, phase, hz, out)
