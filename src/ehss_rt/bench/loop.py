"""`ehss-rt bench loop --seconds N [--config FILE] --json`: the 1 kHz loop with the
proposed controller on the real-time simulated rig, against the bare timing floor.

One run, interleaved: cycles of [floor c s][service c s] (c ~ 10 s, N s of each in
total), so the drift of a noisy shared machine hits both alike. The floor is the very
same FixedRateLoop wake-up (sleep until spin_us before the deadline, then spin; the same
real-time settings applied on its own thread) with an empty body, so `lateness_us` vs
`floor_lateness_us` isolates what the service costs the wake-up. Each service window is
a fresh service, measured after a 1 s warm-up (activation, trajectory start); its
per-period lateness and compute time are read from the telemetry ring, exactly.

`compute_us`: wake-up to the end of rig.write (estimator, reference, controller,
supervisor, rig I/O) minus the simulated plant's own integration, which is `plant_us`
(on a real rig the physics costs the controller nothing). `step_us`: the law's step
alone, as the period calls it (ControllerSlot.step_us; part of compute_us, its timing
adds two clock reads a period).
Targets: lateness p99 <= 1.5 x floor p99 + 50 us; compute p99 <= 100 us; step p99 <=
10 us; 0 faults.

`--tail`: what the slowest periods were. Each period's wall time and the loop thread's
own CPU time over it (CLOCK_THREAD_CPUTIME_ID, around the period body); a period above
the wall-time p99 whose CPU time is under half its wall time spent the rest off the CPU
(preempted by another process, or waiting for the GIL), not in our code. Also counted:
garbage collections on the loop thread, and the gap since the previous period of the
periods in the CPU-time tail (a period after a preemption runs on cold caches).
"""

from __future__ import annotations

import argparse
import gc
import json
import threading
import time
from typing import Any

import numpy as np

from ehss_rt.config import ConfigError, config_from_dict, load_config
from ehss_rt.loop import FixedRateLoop, Histogram, LoopConfig
from ehss_rt.service import Service
from ehss_rt.telemetry import FAULT_CODES

WARMUP_S = 1.0  # activation and trajectory start, excluded from each service window
CYCLE_S = 10.0  # service window per cycle; each is preceded by a floor window as long


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", default="proposed", help="controller the loop runs")
    p.add_argument("--rate-hz", type=float, default=None, help="loop rate (default: config)")
    p.add_argument("--sched-fifo", type=int, default=None, help="SCHED_FIFO priority (0 = off)")
    p.add_argument(
        "--cpu",
        type=int,
        action="append",
        default=None,
        help="pin the loop thread to this CPU (repeatable)",
    )
    p.add_argument("--tail", action="store_true",
                   help="also attribute the slowest periods: off-CPU vs in our code, GC")


def _floor(cfg: LoopConfig, seconds: float) -> Histogram:
    """Empty-body loop on its own thread with the same RT settings as the service loop."""
    lp = FixedRateLoop(cfg, lambda k, t, lat: 0.0)
    th = threading.Thread(
        target=lp.run,
        kwargs={"max_periods": max(1, int(seconds * cfg.rate_hz))},
        name="ehss-rt-floor",
    )
    th.start()
    th.join()
    return lp.lateness


def _rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return round(int(line.split()[1]) / 1024.0, 1)
    except OSError:
        pass
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def _merge(a: Histogram, b: Histogram) -> Histogram:
    h = Histogram(a.n_bins * a.bin_us, a.bin_us)
    h.bins = [x + y for x, y in zip(a.bins, b.bins, strict=True)]
    h.count = a.count + b.count
    h.max = max(a.max, b.max)
    h.total = a.total + b.total
    return h


def _bench_config(args: argparse.Namespace) -> Any:
    base = load_config(args.config)
    data = base.model_dump()
    if data["rig"]["backend"] != "sim":
        raise ConfigError("rig.backend: bench loop runs the simulated rig ('sim')")
    data["rig"]["options"] = {**data["rig"]["options"], "mode": "realtime"}
    data["loop"]["mode"] = "realtime"
    if args.rate_hz is not None:
        data["loop"]["rate_hz"] = args.rate_hz
    if args.sched_fifo is not None:
        data["loop"]["sched_fifo"] = args.sched_fifo
    if args.cpu:
        data["loop"]["cpu_affinity"] = args.cpu
    data["controller"]["name"] = args.controller
    data["channel"]["enabled"] = False
    return config_from_dict(data, args.config or "<built-in>")


def _service_segment(cfg: Any, seconds: float, acc: dict[str, Any]) -> None:
    """One service window: fresh service, activate, track, warm up, measure `seconds`."""
    svc = Service(cfg)
    probe = _TailProbe(svc) if acc.get("tail") is not None else None
    svc.start()
    ring = svc.telemetry
    try:
        svc.call("activate")
        svc.call("load_trajectory", {"spec": cfg.reference.model_dump(exclude_none=True)})
        svc.call("start")
        time.sleep(WARMUP_S)
        lp = svc.loop
        over0, faults0 = lp.overruns, svc.sup.faults
        plant0 = list(svc.plant_us.bins)
        nxt = ring.head
        step = Histogram(max_us=2000.0, bin_us=0.1)
        svc.core.slot.step_us = step  # the law's step, timed by the loop from now on
        if probe is not None:
            probe.k0 = nxt
        t_end = time.monotonic() + seconds
        lat, comp = acc["lat"], acc["comp"]
        while True:
            done = time.monotonic() >= t_end
            cols, n2 = ring.read(nxt, ring.capacity)
            if cols["seq"]:
                acc["lost"] += cols["seq"][0] - nxt
                for v in cols["lateness_us"]:
                    lat.add(v)
                for v in cols["compute_us"]:
                    comp.add(v)
            nxt = n2
            if done:
                break
            time.sleep(min(0.5, max(0.0, t_end - time.monotonic())))
        svc.core.slot.step_us = None
        acc["step"] = _merge(acc["step"], step)
        if probe is not None:
            probe.k1 = ring.head
        acc["overruns"] += lp.overruns - over0
        acc["faults_in_window"] += svc.sup.faults - faults0
        plant = acc["plant"]
        for i, (a, b) in enumerate(zip(plant0, svc.plant_us.bins, strict=True)):
            plant.bins[i] += b - a
        plant.count = sum(plant.bins)
        plant.max = max(plant.max, svc.plant_us.max)
        acc["rt"] = svc.health()["loop"]["rt"]
        st = svc.status()
        acc["states_at_end"].append(st["state"])
        acc["rss_mb"] = max(acc["rss_mb"], _rss_mb())
    finally:
        final = svc.stop()
        if probe is not None:
            probe.close(acc["tail"])
    acc["faults"] += final["health"]["faults"]  # warm-up included
    for code, n in final["health"]["fault_counts"].items():
        acc["fault_counts"][code] = acc["fault_counts"].get(code, 0) + n
    acc["rig"] = final["health"]["rig"]


class _TailProbe:
    """Per-period wall and thread-CPU time around the loop's body, and the loop thread's
    garbage collections (module docstring, `--tail`)."""

    N = 1 << 16  # periods kept (65 s at 1 kHz)

    def __init__(self, svc: Service) -> None:
        self.enter = np.zeros(self.N)
        self.wall = np.zeros(self.N)
        self.cpu = np.zeros(self.N)
        self.gc: list[float] = []
        self.k0 = self.k1 = 0
        body, enter, wall, cpu, mask = svc.loop.body, self.enter, self.wall, self.cpu, self.N - 1
        pc, tt = time.perf_counter, time.thread_time

        def timed(k: int, t: float, lat_us: float) -> float:
            w0, c0 = pc(), tt()
            r = body(k, t, lat_us)
            i = k & mask
            cpu[i], wall[i], enter[i] = tt() - c0, pc() - w0, w0
            return r

        svc.loop.body = timed
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start" and threading.current_thread().name == "ehss-rt-loop":
            self.gc.append(time.perf_counter())

    def close(self, out: dict[str, Any]) -> None:
        gc.callbacks.remove(self._on_gc)
        k = np.arange(self.k0, self.k1) & (self.N - 1)
        if len(k) < 100:
            return
        wall, cpu, enter = self.wall[k] * 1e6, self.cpu[k] * 1e6, self.enter[k]
        slow = wall > np.percentile(wall, 99)
        hot = cpu > np.percentile(cpu, 99)
        gap = np.diff(enter, prepend=enter[0]) * 1e6
        gcs = np.asarray([t for t in self.gc if enter[0] <= t <= enter[-1] + 0.01])
        with_gc = np.zeros(len(k), bool)
        if gcs.size:
            i = np.searchsorted(enter, gcs, side="right") - 1
            with_gc[i[i >= 0]] = True
        for key, v in (("periods", len(k)), ("wall_tail", int(slow.sum())),
                       ("wall_tail_off_cpu", int((slow & (cpu < 0.5 * wall)).sum())),
                       ("wall_tail_with_gc", int((slow & with_gc).sum())),
                       ("gc_on_loop_thread", int(gcs.size)),
                       ("cpu_tail", int(hot.sum()))):
            out[key] = out.get(key, 0) + v
        out.setdefault("_wall", []).append(wall)
        out.setdefault("_cpu", []).append(cpu)
        out.setdefault("_hot_gap", []).append(gap[hot])
        out.setdefault("_gap", []).append(gap[1:])


def _tail_summary(t: dict[str, Any]) -> dict[str, Any]:
    def pct(parts: list[np.ndarray], q: tuple[float, ...] = (50.0, 99.0, 100.0)) -> list[float]:
        a = np.concatenate(parts) if parts else np.zeros(1)
        return [round(float(np.percentile(a, x)), 1) for x in q]

    out = {k: v for k, v in t.items() if not k.startswith("_")}
    out["period_wall_us_p50_p99_max"] = pct(t.get("_wall", []))  # plant included
    out["period_cpu_us_p50_p99_max"] = pct(t.get("_cpu", []))
    out["cpu_tail_gap_since_previous_us_p10_p50_p90"] = pct(t.get("_hot_gap", []),
                                                            (10.0, 50.0, 90.0))
    out["gap_since_previous_us_p50"] = pct(t.get("_gap", []), (50.0,))[0]
    return out


def run(args: argparse.Namespace) -> int:
    cfg = _bench_config(args)
    seconds = float(args.seconds)
    t_wall = time.monotonic()
    # interleaved cycles [floor c][service c], so a noisy machine's drift hits both alike
    n_cycles = max(1, round(seconds / CYCLE_S))
    c = seconds / n_cycles
    acc: dict[str, Any] = {
        "lat": Histogram(),
        "comp": Histogram(),
        "plant": Histogram(),
        "step": Histogram(max_us=2000.0, bin_us=0.1),
        "lost": 0,
        "overruns": 0,
        "faults": 0,
        "faults_in_window": 0,
        "fault_counts": {},
        "states_at_end": [],
        "rss_mb": 0.0,
        "rt": {},
        "rig": {},
        "tail": {} if getattr(args, "tail", False) else None,
    }
    floor = Histogram()
    for _ in range(n_cycles):
        floor = _merge(floor, _floor(cfg.loop, c))
        _service_segment(cfg, c, acc)
    lat, comp, plant = acc["lat"], acc["comp"], acc["plant"]
    over, faults, faults_window = acc["overruns"], acc["faults"], acc["faults_in_window"]
    rt, rss = acc["rt"], acc["rss_mb"]

    lat_s = lat.summary()
    floor_s = floor.summary()
    comp_s = comp.summary((50.0, 99.0))
    lat_limit = 1.5 * floor_s["p99"] + 50.0
    out: dict[str, Any] = {
        "rate_hz": cfg.loop.rate_hz,
        "periods": lat.count,
        "lateness_us": lat_s,
        "floor_lateness_us": floor_s,
        "compute_us": comp_s,
        "plant_us": plant.summary((50.0, 99.0)),
        "step_us": acc["step"].summary((50.0, 99.0)),
        "late_over_1ms": lat.count_above(1000.0),
        "floor_late_over_1ms": floor.count_above(1000.0),
        "overruns": over,
        "faults": faults,
        "faults_in_window": faults_window,
        "rt": rt,
        "rss_mb": rss,
        "controller": cfg.controller.name,
        "reference": cfg.reference.name,
        "seconds": seconds,
        "floor_periods": floor.count,
        "cycles": n_cycles,
        "samples_missed_by_reader": acc["lost"],
        "states_at_end": acc["states_at_end"],
        "fault_counts": acc["fault_counts"],
        "rig": acc["rig"],
        "targets": {
            "lateness_p99_limit_us": round(lat_limit, 1),
            "lateness_p99_ok": lat_s["p99"] <= lat_limit,
            "compute_p99_limit_us": 100.0,
            "compute_p99_ok": comp_s["p99"] <= 100.0,
            "step_p99_limit_us": 10.0,
            "step_p99_ok": acc["step"].summary((99.0,))["p99"] <= 10.0,
            "faults_ok": faults == 0,
        },
        "wall_s": round(time.monotonic() - t_wall, 1),
        "known_fault_codes": list(FAULT_CODES[1:]),
    }
    if acc["tail"] is not None:
        out["tail"] = _tail_summary(acc["tail"])
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"bench loop: {out['periods']} periods at {cfg.loop.rate_hz:g} Hz, "
            f"{cfg.controller.name} on the real-time sim rig"
        )
        print("                 p50      p99     p99.9      max")
        for name, s in (("lateness", lat_s), ("floor", floor_s)):
            print(f"  {name:<9} {s['p50']:>8} {s['p99']:>8} {s['p999']:>9} {s['max']:>8} us")
        print(f"  compute   {comp_s['p50']:>8} {comp_s['p99']:>8} {'':>9} {comp_s['max']:>8} us")
        print(f"  plant     {out['plant_us']['p50']:>8} {out['plant_us']['p99']:>8}")
        st = out["step_us"]
        print(f"  step      {st['p50']:>8} {st['p99']:>8} {'':>9} {st['max']:>8} us")
        print(
            f"  late > 1 ms: {out['late_over_1ms']} (floor {out['floor_late_over_1ms']}), "
            f"overruns {over}, faults {faults}, rss {rss} MB"
        )
        print(f"  targets: {out['targets']}")
    return 0
