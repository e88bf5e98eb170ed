"""`ehss-rt bench recording --seconds S [--json]`: what a long recording costs the host.

S seconds of 1 kHz telemetry (the ring's 13 fields, batches of 10 samples as the host
link sends them, values from a real lock-step run of the proposed controller) written
through the crash-safe MCAP writer (ehss_rt.telemetry_mcap) with a chunk flushed every
1000 samples (the recorder's once per second). Measured: CPU seconds per recorded
second (the write cost), bytes per sample, and the process's RSS before, during (every
simulated minute) and after: flat memory means the growth stays near zero however long
the recording. Baseline in the same run: the in-memory Recording of CSV/NPZ runs.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from ehss_rt.bench.fuzz import rss_mb


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--baseline-seconds", type=float, default=60.0,
                   help="seconds kept in memory by the in-memory Recording (baseline)")


def _batches(cols: dict[str, list], n_samples: int):
    """Batches of 10 samples with advancing seq and t, values cycled from `cols`, each
    through msgpack as the host receives it (fresh objects, as off the wire)."""
    from ehss_rt.channel.codec import decode, encode

    n0 = len(cols["seq"])
    for s0 in range(0, n_samples, 10):
        b = {f: [v[(s0 + i) % n0] for i in range(10)] for f, v in cols.items()}
        b["seq"] = list(range(s0, s0 + 10))
        b["t"] = [(s0 + i) * 1e-3 for i in range(10)]
        yield decode(encode(b))


def run(args: argparse.Namespace) -> int:
    from ehss_rt.bench.plausibility import lockstep_run  # noqa: F401  (import cost first)
    from ehss_rt.host.recorded_run import Recording
    from ehss_rt.telemetry import TelemetryRing
    from ehss_rt.telemetry_mcap import McapWriter, read_mcap

    if not args.seconds > 0:
        raise SystemExit("ehss-rt bench recording: --seconds must be > 0")
    src = _sample_columns()
    n = int(args.seconds * 1000)
    out: dict = {"seconds": args.seconds, "samples": n}
    with tempfile.TemporaryDirectory(prefix="ehss-rec-") as tmp:
        path = Path(tmp) / "long.mcap"
        rss = [rss_mb()]
        c0, t0 = time.process_time(), time.perf_counter()
        w = McapWriter(path, TelemetryRing.FIELDS, {"bench": "recording"}, flush_s=3600.0)
        for i, b in enumerate(_batches(src, n)):
            w.write(b)
            if i % 100 == 99:
                w.flush()  # one chunk per recorded second, as the recorder does
            if i % 6000 == 5999:
                rss.append(rss_mb())
        w.close({"lost": 0})
        cpu = time.process_time() - c0
        out["mcap"] = {"cpu_s": round(cpu, 2), "cpu_s_per_recorded_s": round(cpu / args.seconds, 4),
                       "wall_s": round(time.perf_counter() - t0, 2),
                       "bytes_per_sample": round(path.stat().st_size / n, 1),
                       "file_mb": round(path.stat().st_size / 1e6, 1),
                       "rss_mb": [round(x, 1) for x in rss],
                       "rss_growth_mb": round(rss[-1] - rss[0], 2)}
        c0 = time.process_time()
        back = read_mcap(path)
        out["mcap"]["read_s"] = round(time.process_time() - c0, 2)
        out["mcap"]["read_samples"] = len(back)
        del back
    # baseline: the in-memory Recording (what `run --record x.csv` keeps until the end)
    nb = int(args.baseline_seconds * 1000)
    r0 = rss_mb()
    c0 = time.process_time()
    rec = Recording(TelemetryRing.FIELDS)
    for b in _batches(src, nb):
        rec.add_batch(b)
    out["in_memory_baseline"] = {
        "seconds": args.baseline_seconds, "cpu_s_per_recorded_s": round(
            (time.process_time() - c0) / args.baseline_seconds, 4),
        "rss_growth_mb": round(rss_mb() - r0, 2),
        "rss_mb_per_recorded_minute": round((rss_mb() - r0) / (args.baseline_seconds / 60), 2),
    }
    out["targets"] = {"memory_flat": out["mcap"]["rss_growth_mb"] < 5.0}
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0


def _sample_columns() -> dict[str, list]:
    """Two seconds of real telemetry: a lock-step service run of the proposed controller."""
    from ehss_sim.sim_rig import SimRig

    from ehss_rt.config import config_from_dict
    from ehss_rt.service import Service

    cfg = config_from_dict({"loop": {"mode": "lockstep"}, "controller": {"name": "proposed"}})
    svc = Service(cfg, SimRig.from_config(cfg))
    svc.start()
    try:
        svc.call("load_trajectory", {"spec": {"name": "exp-sine"}, "duration": 5.0})
        svc.call("activate")
        svc.call("start")
        svc.wait_periods(2500, timeout=60.0)
        cols, _ = svc.telemetry.read(svc.telemetry.head - 2000, 2000)
    finally:
        svc.stop()
    return cols
