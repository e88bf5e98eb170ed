"""`ehss-rt bench fuzz --messages N [--json]`: the host link under N fuzzed requests.

The service runs in real time on the simulated rig, the axis tracking exp-sine with the
proposed controller, with its real host link. A fuzzer in ANOTHER process holds the
claim (so that requests reach the deepest validation) and sends N messages, one at a
time, each waiting for its reply: mutations of valid requests (bit flips, truncation,
type swaps of fields, huge and deeply nested structures, odd unicode, NaN/inf, wrong
protocol versions, oversize) and raw random bytes, seeded. The valid templates are
chosen so that even an accepted one changes nothing the axis is doing (status,
health, hello, config, heartbeat, the current controller and its own gains, a
trajectory loaded but not started).

Measured: every reply is one of the documented replies (`ok`, or `error` with a code
from the protocol's ERROR_CODES) and an oversize message gets none (the socket drops
it, as docs/protocol.md says); the axis state, controller, reference and fault, sampled
every millisecond by the service process, never change; the loop's lateness p99 under
the fuzz vs an idle window of the same length in the same run; faults latched; the
service process's RSS before and after. Targets: 100 % answered as specified;
lateness ratio <= 1.2; 0 faults; RSS growth < 5 MB.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import random
import signal
import time
from typing import Any

import numpy as np

from ehss_rt.controllers.gains import numeric_gains
from ehss_rt.telemetry import RING_CAPACITY

TEMPLATES: list[dict[str, Any]] = [
    {"type": "status"}, {"type": "health"}, {"type": "hello", "client": "fuzz"},
    {"type": "config"}, {"type": "heartbeat"}, {"type": "claim"},
    {"type": "select_controller", "name": "proposed"},
    {"type": "load_trajectory", "spec": {"name": "exp-sine"}, "duration": 5.0},
]
KINDS = ("bitflip", "truncate", "typeswap", "huge", "deep", "unicode", "nonfinite", "version",
         "oversize", "random", "valid")
WEIGHTS = (10, 10, 10, 3, 5, 10, 10, 10, 1, 10, 10)  # oversize: each waits for no reply
ODD = ["\u0000", "\ud7ff", "\U0001f4a5", "e\u0301", "\u202e", "𝔁", "\ufeff", "ß" * 50]


def rss_mb(pid: int | str = "self") -> float:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except FileNotFoundError:  # that process is gone
        pass
    return math.nan


def _deep(n: int) -> Any:
    v: Any = 0
    for _ in range(n):
        v = [v]
    return v


def mutate(rng: random.Random, gains: dict[str, float], max_bytes: int) -> tuple[bytes, str]:
    """One fuzzed message and its kind."""
    from ehss_rt.channel.codec import encode

    sg = {"type": "set_gains", "controller": "proposed", "gains": dict(gains)}
    base = dict(rng.choice([*TEMPLATES, sg]))
    base.update(v=1, id=rng.randrange(1 << 31))
    kind = rng.choices(KINDS, WEIGHTS)[0]
    if kind == "random":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), kind
    if kind == "oversize":
        return b"\x91" + b"\xc4" * (max_bytes + 16), kind  # larger than max_message_bytes
    if kind == "typeswap":
        k = rng.choice(list(base))
        base[k] = rng.choice([None, True, -1, 1.5, "x", [], {}, b"\x00"])
    elif kind == "huge":
        base[rng.choice(["spec", "gains", "junk"])] = {str(i): i for i in range(5000)}
    elif kind == "deep":
        base["spec"] = _deep(rng.randrange(50, 400))
    elif kind == "unicode":
        base[rng.choice(["type", "client", "name", "junk"])] = "".join(rng.choices(ODD, k=8))
    elif kind == "nonfinite":
        val = rng.choice([math.nan, math.inf, -math.inf])
        if base["type"] == "set_gains":
            base["gains"][rng.choice(list(base["gains"]))] = val
        else:
            base["duration"] = val
    elif kind == "version":
        base["v"] = rng.choice([0, 2, -1, 99, "1", 1.0])
    try:
        raw = encode(base)
    except Exception:
        raw = b"\xc1"  # never-used msgpack byte
    if kind == "bitflip":
        b = bytearray(raw)
        for _ in range(rng.randrange(1, 4)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        raw = bytes(b)
    elif kind == "truncate":
        raw = raw[: rng.randrange(len(raw))]
    return raw, kind


def _fuzzer(cmd: str, n: int, seed: int, gains: dict[str, float], max_bytes: int,
            q: Any, cpus: list[int] | None = None) -> None:
    """Child process: claim, then N fuzzed messages; every reply checked."""
    from ehss_rt.channel.client import Client
    from ehss_rt.channel.messages import ERROR_CODES

    if cpus:
        os.sched_setaffinity(0, cpus)

    rng = random.Random(seed)
    out: dict[str, Any] = {"sent": 0, "ok": 0, "error": 0, "dropped_oversize": 0,
                           "unanswered": 0, "bad_replies": [], "codes": {}, "kinds": {},
                           "reconnects": 0}
    c = Client(cmd, timeout=2.0, name="fuzz")
    c.claim(heartbeat=False)  # the fuzzed messages themselves keep it
    # oversize messages go on a socket of their own: the server drops the message AND
    # disconnects that peer (ZMQ_MAXMSGSIZE), which would cost the commander its claim
    side = Client(cmd, timeout=2.0, name="fuzz-oversize")
    t0 = time.perf_counter()
    for _ in range(n):
        raw, kind = mutate(rng, gains, max_bytes)
        out["kinds"][kind] = out["kinds"].get(kind, 0) + 1
        out["sent"] += 1
        if kind == "oversize":
            side.send_raw(raw)
            if side.recv_reply(0.05) is None:
                out["dropped_oversize"] += 1  # as specified: no reply
            else:
                out["bad_replies"].append("oversize message answered")
            continue
        c.send_raw(raw)
        reply = c.recv_reply(2.0)
        if reply is None:
            out["unanswered"] += 1
            continue
        t = reply.get("type")
        if t == "ok":
            out["ok"] += 1
        elif t == "error" and reply.get("code") in ERROR_CODES:
            out["error"] += 1
            out["codes"][reply["code"]] = out["codes"].get(reply["code"], 0) + 1
        else:
            out["bad_replies"].append(repr(reply)[:200])
    out["wall_s"] = time.perf_counter() - t0
    try:
        c.release()
    except Exception as exc:
        out["release_error"] = str(exc)
    c.close()
    side.close()
    q.put(out)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--messages", type=int, default=100_000, help="fuzzed host-link messages")
    p.add_argument("--seed", type=int, default=1, help="fuzz seed")
    p.add_argument("--warmup", type=int, default=1000,
                   help="fuzzed messages before the RSS baseline (first-use allocations)")
    p.add_argument("--idle-s", type=float, default=4.0,
                   help="each of the two idle windows (before and after the fuzz) [s]")
    p.add_argument("--ring", type=int, default=RING_CAPACITY,
                   help="the service's telemetry ring [samples, a power of two >= 256]; "
                   "the RSS baseline waits until it has wrapped (16.4 s at 1 kHz for "
                   f"the default {RING_CAPACITY})")
    from ehss_rt.bench.faults_can import add_can_arguments

    add_can_arguments(p)
    p.add_argument("--isolate-loop", action="store_true",
                   help="the loop on the last CPU, the fuzzer on the "
                   "others (a rig's isolated core, deploy/README.md)")
    p.add_argument("--can-frames", type=int, default=0,
                   help="also N frames onto the CAN bus into the driver (bench/fuzz_can.py)")
    p.add_argument("--lockstep", action="store_true",
                   help="CAN side: the loop and the emulator in lock-step with limits for a "
                   "slow harness, so no fault is the machine's timing (what the tests run)")


def _lateness(svc: Any, lo: int, hi: int) -> np.ndarray:
    cols, _ = svc.telemetry.read(lo, hi - lo)
    return np.asarray(cols["lateness_us"], dtype=float)


def run(args: argparse.Namespace) -> int:
    if args.can_frames < 0:
        raise SystemExit("ehss-rt bench fuzz: --can-frames must be >= 0")
    from ehss_rt.bench.faults_can import check_can_arguments

    check_can_arguments(args, "fuzz")
    if args.messages == 0 and args.can_frames > 0:  # the CAN side alone
        import tempfile
        from pathlib import Path

        from ehss_rt.bench.fuzz_can import run_can_fuzz

        with tempfile.TemporaryDirectory(prefix="ehss-fuzz-can-") as tmp:
            can_out = run_can_fuzz(args.can_frames, args.seed, args.sched_fifo, Path(tmp),
                                   args.arm_s, args.rate_hz, args.lockstep)
        print(json.dumps({"can": can_out}) if args.json else json.dumps({"can": can_out},
                                                                        indent=1))
        return 0
    if args.messages < 1:
        raise SystemExit("ehss-rt bench fuzz: --messages must be >= 1")
    if not args.idle_s > 0:
        raise SystemExit("ehss-rt bench fuzz: --idle-s must be > 0")
    if args.ring < 256 or args.ring & (args.ring - 1):
        raise SystemExit("ehss-rt bench fuzz: --ring must be a power of two >= 256")
    import tempfile
    from pathlib import Path

    from ehss_rt.bench.faults import Rig

    t_wall = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ehss-fuzz-") as tmp:
        from ehss_rt.bench.can import placement

        # the loop on the last CPU, the fuzzer on the others (bench can's split layout)
        host, dev = placement("split" if args.isolate_loop else "shared")
        loop_cpus, other = host or None, dev or None
        r = Rig(Path(tmp), args.sched_fifo, supervisor={},  # the default supervisor
                loop_cpus=loop_cpus, ring_capacity=args.ring, arm_s=args.arm_s)
        svc = r.svc
        try:
            if not r.track():
                raise SystemExit(f"ehss-rt bench fuzz: the axis does not track: {r.last_error}")
            ctx = mp.get_context("spawn")
            q = ctx.Queue()
            fargs = (r.srv.command_endpoint, args.warmup, args.seed + 1, _gains(svc),
                     r.cfg.channel.max_message_bytes, q)
            if args.warmup > 0:  # first-use allocations (imports, arenas) before RSS
                w = ctx.Process(target=_fuzzer, args=fargs)
                w.start()
                w.join(600)
                q.get(timeout=30)
            # the telemetry ring holds one float object per field and sample once it has
            # filled: 5.3 MB over the first 16.4 s of the default ring, then flat
            # (measured); the baseline is taken after it has wrapped, so the growth is the
            # fuzz's, not the ring's
            while svc.telemetry.head < svc.telemetry.capacity + 1000:
                time.sleep(0.1)
            snap0 = _snapshot(svc)
            faults0 = svc.sup.faults
            rss0 = rss_mb()
            # idle window, the fuzz, an idle window again: lateness from the ring, chunked;
            # the same probe (the rig's snapshot every millisecond, in this process) in
            # all three, so the idle baseline carries the probe's own GIL share too
            changed: list[dict[str, Any]] = []
            lat_idle = _collect(svc, args.idle_s, None, snap0, changed)
            child = ctx.Process(target=_fuzzer, args=(
                r.srv.command_endpoint, args.messages, args.seed, _gains(svc),
                r.cfg.channel.max_message_bytes, q, other))
            child.start()
            lat_fuzz, pairs = _interleaved(svc, child, snap0, changed)
            child.join(30)
            res = q.get(timeout=30) if not q.empty() else {"error": "fuzzer gave no result"}
            lat_idle = np.concatenate([lat_idle, _collect(svc, args.idle_s, None, snap0,
                                                           changed)])
            rss1 = rss_mb()
            faults = svc.sup.faults - faults0
        finally:
            r.close()
    p99i = float(np.percentile(lat_idle, 99)) if lat_idle.size else math.nan
    p99f = float(np.percentile(lat_fuzz, 99)) if lat_fuzz.size else math.nan
    answered = res.get("ok", 0) + res.get("error", 0) + res.get("dropped_oversize", 0)
    paired = _paired(pairs)
    out = {
        "messages": args.messages, "idle_s": args.idle_s, "ring": args.ring, "fuzz": res,
        "answered_as_specified": answered, "answered_fraction": answered / args.messages,
        "rig_changed": changed[:5], "rig_changes": len(changed),
        "isolate_loop": {"loop_cpus": loop_cpus, "fuzzer_cpus": other},
        "lateness_p99_us": {"idle": round(p99i, 1), "fuzz": round(p99f, 1),
                            "ratio": round(p99f / p99i, 3) if p99i > 0 else None},
        "lateness_p99_paired": paired,
        "lateness_p50_us": {"idle": round(float(np.median(lat_idle)), 1),
                            "fuzz": round(float(np.median(lat_fuzz)), 1)},
        "faults": faults, "rss_mb": {"before": round(rss0, 1), "after": round(rss1, 1),
                                     "growth": round(rss1 - rss0, 2)},
        "targets": {"answered_100pct": answered == args.messages and not res.get(
            "bad_replies") and res.get("unanswered", 1) == 0,
            "lateness_ratio_le_1_2": p99f <= 1.2 * p99i,
            "lateness_paired_ratio_le_1_2": (paired.get("ratio_median") or math.inf) <= 1.2,
            "faults_0": faults == 0,
            "rss_growth_lt_5mb": rss1 - rss0 < 5.0, "rig_unchanged": not changed},
        "wall_s": round(time.perf_counter() - t_wall, 1),
    }
    if args.can_frames > 0:  # the CAN side, after the host link's
        from ehss_rt.bench.fuzz_can import run_can_fuzz

        with tempfile.TemporaryDirectory(prefix="ehss-fuzz-can-") as tmp:
            try:  # a CAN side that cannot run keeps the host link's figures
                out["can"] = run_can_fuzz(args.can_frames, args.seed, args.sched_fifo,
                                          Path(tmp), args.arm_s, args.rate_hz, args.lockstep)
            except RuntimeError as exc:
                out["can"] = {"error": str(exc)[-2000:]}
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0


def _gains(svc: Any) -> dict[str, float]:
    """The running controller's own numeric gains (a set_gains of them changes nothing;
    the host link sets numbers only: the NN laws' `leakage` choice is the config's)."""
    return numeric_gains(svc.core.slot.ctrl.gains)


def _snapshot(svc: Any) -> dict[str, Any]:
    st = svc.status()
    ref = st["reference"]
    return {"state": st["state"], "controller": st["controller"], "fault": st["fault"],
            "mode": ref["mode"], "name": ref.get("name")}


PAIR_S = 0.5  # fuzz / paused windows: a pause stays well inside heartbeat_timeout_s (1 s)


def _interleaved(svc: Any, child: Any, snap0: dict, changed: list
                 ) -> tuple[np.ndarray, list[tuple[float, float]]]:  # fmt: skip
    """The fuzz's lateness, and (fuzz p99, paused p99) of adjacent PAIR_S windows: the
    fuzzer is stopped (SIGSTOP) for every second window, so idle and fuzz alternate
    every half second and the machine's drift (p99 idle moves 10x between minutes here)
    falls out of each pair's ratio."""
    fuzz, pairs = [], []
    while child.is_alive():
        f = _collect(svc, PAIR_S, child, snap0, changed)
        fuzz.append(f)
        if not child.is_alive():
            break
        os.kill(child.pid, signal.SIGSTOP)
        try:
            i = _collect(svc, PAIR_S, None, snap0, changed)
        finally:
            os.kill(child.pid, signal.SIGCONT)
        if f.size >= 100 and i.size >= 100:
            pairs.append((float(np.percentile(f, 99)), float(np.percentile(i, 99))))
    return (np.concatenate(fuzz) if fuzz else np.zeros(0)), pairs


def _collect(svc: Any, seconds: float | None, child: Any, snap0: dict | None = None,
             changed: list | None = None) -> np.ndarray:
    """Lateness of the periods in the window (from the ring, in chunks); the rig's
    snapshot compared every millisecond when `snap0` is given."""
    out = []
    nxt = svc.telemetry.head
    # read well before the ring overwrites what has not been read (a small --ring)
    chunk = min(2000, svc.telemetry.capacity // 4)
    t_end = None if seconds is None else time.monotonic() + seconds
    while True:
        done = (t_end is not None and time.monotonic() >= t_end) or (
            child is not None and not child.is_alive())
        if snap0 is not None and changed is not None:
            s = _snapshot(svc)
            if s != snap0:
                changed.append(s)
                snap0 = s
        head = svc.telemetry.head
        if head - nxt > chunk or done:
            out.append(_lateness(svc, nxt, head))
            nxt = head
        if done:
            break
        time.sleep(0.001)
    return np.concatenate(out) if out else np.zeros(0)


def _paired(pairs: list[tuple[float, float]]) -> dict[str, Any]:
    """The interleaved windows' figures: the median over pairs of fuzz p99 / paused p99,
    and the medians of each."""
    if not pairs:
        return {"pairs": 0}
    r = [f / i for f, i in pairs if i > 0]
    return {"pairs": len(pairs), "window_s": PAIR_S,
            "ratio_median": round(float(np.median(r)), 3) if r else None,
            "ratio_p75": round(float(np.percentile(r, 75)), 3) if r else None,
            "fuzz_p99_median_us": round(float(np.median([f for f, _ in pairs])), 1),
            "paused_p99_median_us": round(float(np.median([i for _, i in pairs])), 1)}
