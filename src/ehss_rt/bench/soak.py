"""`ehss-rt bench soak --minutes M [--json]`: the whole system for M minutes.

Inside a private network namespace the benchmark creates (only `lo`; deleted at the
end, also on Ctrl-C), four real processes: `ehss-rt rig-emulator` (the plant behind the
CAN frames), `ehss-rt serve` on the CAN rig over python-can udp_multicast with its host
link on the namespace's loopback, `ehss-host record` writing every sample to MCAP
(one file per minute), and a commanding client that, holding the claim, cycles
trajectories (exp-sine, sim-multisine, exp-square, a streamed sine), controllers (pid,
dsc, proposed, bumpless switches while tracking) and gains for the whole time.

Per minute, from the recording: samples, sequence gaps, loop lateness and compute
p50/p99/max; from /proc: the service's RSS. At the end, from the service's and the
emulator's own statistics: CAN frames sent and lost, faults. Targets over 10 minutes: 0
telemetry samples lost, 0 CAN frames lost, 0 faults, RSS growth < 5 MB, no per-minute
p99 (lateness, compute) above 2x the first minute's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ehss_rt.procs import EHSS_HOST, EHSS_RT, stop_process

PORTS = (7410, 7411)  # inside the private namespace: nothing else there uses them

_COMMANDER = r"""
import itertools, sys, time
from ehss_rt.channel.client import Client, ChannelError
end = time.monotonic() + float(sys.argv[1])
c = Client("tcp://127.0.0.1:7410", timeout=3.0, name="soak-commander")
c.claim()
st = c.request("status")
pre = st["fault"]
if pre is not None:  # latched before any command (start-up): reported, then reset
    print(f"commander: fault before the soak: {pre}", file=sys.stderr, flush=True)
    c.request("reset")
c.request("activate")
steps = itertools.cycle([
    ("pid", {"name": "exp-sine"}), ("dsc", {"name": "sim-multisine"}),
    ("proposed", {"name": "exp-square"}), ("proposed", "stream"),
])
n = errors = resets = 0
while time.monotonic() < end:
    ctrl, spec = next(steps)
    try:
        c.request("select_controller", name=ctrl)  # bumpless while tracking
        st = c.request("status")
        if spec == "stream":
            x0 = st["x"]
            import math
            pts = [[0.01 * i, x0 + 0.002 * math.sin(2 * math.pi * 0.01 * i)] for i in range(1, 400)]
            c.request("stream_setpoints", points=pts)
        else:
            c.request("load_trajectory", spec=spec, duration=4.0, approach=True)
            c.request("start", approach=True)
        g = c.request("config")["controller"].get(ctrl.split("-")[0]) or {}
        g = {k: v for k, v in g.items() if type(v) in (int, float)}  # numeric gains only
        if g:
            c.request("set_gains", controller=ctrl, gains=g)
        n += 1
    except ChannelError as exc:
        errors += 1
        print(f"commander: {exc}", file=sys.stderr, flush=True)
    try:
        st = c.request("status")
        if st["fault"] is not None:  # counted by the service; reset so the soak goes on
            print(f"commander: fault during the soak: {st['fault']}", file=sys.stderr,
                  flush=True)
            c.request("reset")
            resets += 1
            c.request("activate")
    except ChannelError as exc:  # e.g. the next fault latched between reset and activate
        errors += 1
        print(f"commander: {exc}", file=sys.stderr, flush=True)
    time.sleep(max(0.0, min(5.0, end - time.monotonic())))  # not past the end
try:
    c.request("deactivate")
    c.release()
except ChannelError as exc:
    print(f"commander: {exc}", file=sys.stderr, flush=True)
import json
print(json.dumps({"cycles": n, "errors": errors, "resets": resets,
                  "fault_before_soak": pre}), flush=True)
"""


def _wait_line(proc: subprocess.Popen[str], marker: str, timeout: float = 60.0) -> None:
    """Read `proc`'s stderr until a line holds `marker` (at most `timeout` s)."""
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line or marker in line:
            return


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=10.0, help="soak duration [min]")
    p.add_argument("--sched-fifo", type=int, default=50,
                   help="SCHED_FIFO priority of the service's and emulator's loops (0 = off)")
    p.add_argument("--out", default=None, help="keep the recordings in this directory")


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _pct(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"n": 0}
    return {"p50": round(float(np.percentile(a, 50)), 1),
            "p99": round(float(np.percentile(a, 99)), 1), "max": round(float(a.max()), 1)}


def _wait_host_link(status_cmd: list[str], service: subprocess.Popen[str],
                    limit_s: float = 60.0) -> None:
    """Until the service answers `status`: its start (imports, the compiled laws) takes
    seconds on a loaded machine, and a recorder or commander started
    before it answers times out."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end and service.poll() is None:
        if subprocess.run(status_cmd, capture_output=True, timeout=limit_s).returncode == 0:
            return
        time.sleep(0.5)
    raise SystemExit(f"ehss-rt bench soak: the service did not answer within {limit_s:.0f} s")


def _wait_recording(work: Path, recorder: subprocess.Popen[str],
                    limit_s: float = 60.0) -> None:
    """Until the recorder has opened its first file (it does at its first telemetry
    sample): the commander's first commands are then in the recording. A recorder that
    exited is the soak's main loop's to report."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        if any(work.glob("soak-*.mcap")) or recorder.poll() is not None:
            return
        time.sleep(0.05)
    raise SystemExit(f"ehss-rt bench soak: the recorder wrote nothing within {limit_s:.0f} s")


def run(args: argparse.Namespace) -> int:
    if not args.minutes > 0:
        raise SystemExit("ehss-rt bench soak: --minutes must be > 0")
    import tomli_w
    from ehss_drivers.netns import PrivateNetns, netns_unavailable_reason
    from ehss_drivers.options import UDP_MULTICAST_GROUP

    from ehss_rt.bench.can import _bench_config  # the CAN benchmark's bus config
    from ehss_rt.telemetry_mcap import read_mcap

    why = netns_unavailable_reason()
    if why is not None:
        raise SystemExit(f"ehss-rt bench soak: no private network namespace: {why}")
    seconds = args.minutes * 60.0
    rt, host = EHSS_RT, EHSS_HOST
    t_wall = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ehss-soak-") as tmp:
        work = Path(args.out) if args.out else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        data = _bench_config(args.config, UDP_MULTICAST_GROUP, 45123, args.sched_fifo)
        data["channel"] = {"enabled": True, "command_port": PORTS[0],
                           "telemetry_port": PORTS[1]}
        data.setdefault("controller", {})["name"] = "proposed"
        cfg = work / "soak.toml"
        cfg.write_text(tomli_w.dumps(data))
        procs: dict[str, subprocess.Popen[str]] = {}
        rss: list[float] = []
        with PrivateNetns("ehss-soak") as ns:
            try:
                procs["emulator"] = subprocess.Popen(
                    ns.cmd([*rt, "rig-emulator", "--config", str(cfg), "--stats"]),
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                # each next process once the last says it is up (fixed sleeps lost the
                # race on a loaded machine: no reply to the recorder's hello)
                _wait_line(procs["emulator"], "rig-emulator: ready")
                procs["service"] = subprocess.Popen(
                    ns.cmd([*rt, "serve", "--config", str(cfg), "--json"]),
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                _wait_host_link(ns.cmd([*host, "status", "--command",
                                        f"tcp://127.0.0.1:{PORTS[0]}", "--telemetry",
                                        f"tcp://127.0.0.1:{PORTS[1]}"]), procs["service"])
                procs["recorder"] = subprocess.Popen(
                    ns.cmd([*host, "record", str(work / "soak.mcap"), "--rotate-s", "60",
                            "--json", "--command", f"tcp://127.0.0.1:{PORTS[0]}",
                            "--telemetry", f"tcp://127.0.0.1:{PORTS[1]}"]),
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                _wait_recording(work, procs["recorder"])
                procs["commander"] = subprocess.Popen(
                    ns.cmd([sys.executable, "-c", _COMMANDER, str(seconds)]),
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                pid = procs["service"].pid
                t_end = time.monotonic() + seconds
                next_rss = time.monotonic()
                while time.monotonic() < t_end:
                    if any(p.poll() is not None for p in procs.values()):
                        break
                    if time.monotonic() >= next_rss:
                        rss.append(_rss_mb(pid))
                        next_rss += 60.0
                    time.sleep(0.5)
                rss.append(_rss_mb(pid))
                procs["commander"].wait(30)
                time.sleep(1.0)
            finally:
                outs = {}
                for name in ("recorder", "commander", "service", "emulator"):
                    p = procs.get(name)
                    if p is None:
                        continue
                    o, e = stop_process(p, timeout=30)
                    outs[name] = (p.returncode, o, e)
        result = _summarise(work, outs, rss, read_mcap)
    result["minutes"] = args.minutes
    result["sched_fifo"] = args.sched_fifo
    result["wall_s"] = round(time.perf_counter() - t_wall, 1)
    print(json.dumps(result) if args.json else json.dumps(result, indent=1))
    return 0


def _last_json(out: str) -> dict[str, Any]:
    """The JSON object a process printed last (one line, or the whole output)."""
    for text in (out, *reversed(out.splitlines())):
        try:
            obj = json.loads(text)
        except ValueError:
            continue
        if isinstance(obj, dict):
            return obj
    return {}


def _summarise(work: Path, outs: dict[str, tuple[int, str, str]], rss: list[float],
               read_mcap: Any) -> dict[str, Any]:
    minutes: list[dict[str, Any]] = []
    seqs_last = None
    lost = 0
    first_p99: dict[str, float] = {}
    drift_ok = True
    for f in sorted(work.glob("soak-*.mcap")):
        rec = read_mcap(f)
        seq = np.asarray(rec.cols.get("seq", []), dtype=np.int64)
        if seq.size == 0:
            continue
        gaps = int(seq[-1] - seq[0] + 1 - seq.size)
        if seqs_last is not None and seq[0] != seqs_last + 1:
            gaps += int(seq[0] - seqs_last - 1)
        seqs_last = int(seq[-1])
        lost += gaps
        lat = _pct(np.asarray(rec.cols["lateness_us"], dtype=float))
        comp = _pct(np.asarray(rec.cols["compute_us"], dtype=float))
        fc = np.asarray(rec.cols["fault"], dtype=np.int64)
        latched = int(np.count_nonzero((fc[1:] != 0) & (fc[:-1] == 0))) + int(fc[0] != 0)
        row = {"file": f.name, "samples": int(seq.size), "gaps": gaps, "lateness_us": lat,
               "compute_us": comp, "faults_latched": latched,
               "fault_samples": int(np.count_nonzero(fc))}
        if not first_p99:
            first_p99 = {"lateness": lat["p99"], "compute": comp["p99"]}
        else:
            drift_ok &= lat["p99"] <= 2 * max(first_p99["lateness"], 1.0)
            drift_ok &= comp["p99"] <= 2 * first_p99["compute"]
        minutes.append(row)
    svc = _last_json(outs.get("service", (0, "", ""))[1])
    emu = _last_json(outs.get("emulator", (0, "", ""))[1])
    recd = _last_json(outs.get("recorder", (0, "", ""))[1])
    h = svc.get("health", {})
    rig = h.get("rig", {})
    can_lost = None
    if rig and emu:
        can_lost = (max(0, rig.get("frames_missing", 0) - rig.get("late", 0))
                    + max(0, rig.get("syncs", 0) - emu.get("syncs", 0))
                    + max(0, rig.get("setpoints_tx", 0) - emu.get("setpoints", 0)
                          - emu.get("rejected", 0)))
    rss_growth = (rss[-1] - rss[1]) if len(rss) > 2 else (rss[-1] - rss[0] if rss else None)
    return {
        "per_minute": minutes, "rss_mb": [round(x, 1) for x in rss],
        "rss_growth_mb_after_first_minute": None if rss_growth is None
        else round(rss_growth, 2),
        "telemetry_lost": lost + int(recd.get("lost", 0)),
        "samples_recorded": sum(m["samples"] for m in minutes),
        "can_frames_tx": (rig.get("frames_tx", 0) + emu.get("frames_tx", 0)) if rig else None,
        "can_frames_lost": can_lost, "faults": h.get("faults"),
        "fault_counts": h.get("fault_counts"),
        "commander": _last_json(outs.get("commander", (0, "", ""))[1]),
        "commander_errors": outs.get("commander", (0, "", ""))[2].strip()[-500:],
        "targets": {"telemetry_lost_0": lost == 0 and recd.get("lost", 1) == 0,
                    "can_frames_lost_0": can_lost == 0, "faults_0": h.get("faults") == 0,
                    "faults_during_soak_0": sum(m["faults_latched"] for m in minutes) == 0,
                    "rss_growth_lt_5mb": rss_growth is not None and rss_growth < 5.0,
                    "p99_drift_le_2x": drift_ok},
        "exit": {k: v[0] for k, v in outs.items()},
        "stderr_tail": {k: v[2][-300:] for k, v in outs.items() if v[0] not in (0, -15)},
    }
