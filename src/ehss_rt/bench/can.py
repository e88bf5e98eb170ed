"""`ehss-rt bench can --seconds N --json`: the service and the CAN rig emulator in two
processes over python-can udp_multicast, inside a private network namespace this command
creates and deletes, and in the same run a raw python-can echo between the same two kinds
of process (the floor the CAN cycle is compared with).

Phase 1: `echo-server` + `echo-client` (1 kHz paced, one frame each way per period).
Phase 2: `ehss-rt rig-emulator --config C --stats` + `ehss-rt serve --config C --activate
--duration N --json --no-channel`: the real commands, the loop at [loop] rate_hz.
Phase 3: the echo again (the floor moves within minutes; the verdict takes the faster).
`--placement split` (the default) runs the loop thread and the echo client on the last
CPU, the emulator and the echo server on the others; `shared` leaves them to the scheduler.

JSON: period_rtt_us (SYNC sent -> every sensor frame of that SYNC received, fresh periods),
raw_echo_rtt_us, lateness_us, compute_us (the service loop), frames_sent (both ends),
frames_lost (frames that never arrived: sensor frames missing at their deadline and never
seen late, SYNCs and setpoints the emulator never got), frames_late (sensor frames that
arrived after the response timeout: their periods were stale), faults (latched supervisor
faults), targets and their verdicts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import tomli_w
from ehss_drivers.netns import PrivateNetns, netns_unavailable_reason
from ehss_drivers.options import UDP_MULTICAST_GROUP

from ehss_rt.procs import EHSS_RT

# period round trip p50 over the raw echo's: the DBC cycle is one SYNC and one setpoint
# out, two sensor frames back; the CANopen one a SYNC out and three nodes' TPDOs back
RTT_RATIO_LIMIT = {"dbc": 1.5, "canopen": 2.0}

ECHO_TX_ID = 0x7E0
ECHO_RX_ID = 0x7E8


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--echo-seconds",
        type=float,
        default=None,
        help="raw echo duration (default: min(seconds, 10))",
    )
    p.add_argument("--port", type=int, default=43113, help="udp_multicast port")
    p.add_argument(
        "--profile",
        choices=["dbc", "canopen"],
        default="dbc",
        help="dbc: the project's DBC frames (backend can); canopen: CiA 408 valve and CiA "
        "406/404 sensors brought up by the canopen library (backend canopen)",
    )
    p.add_argument(
        "--personality",
        default=None,
        help="canopen: the emulator's vendor personality (docs/canopen.md); the bus layout "
        "it needs (one-channel pressure nodes, the 0x6020 position EDS) is set to match",
    )
    p.add_argument(
        "--restarts",
        type=int,
        default=0,
        help="canopen: after the run, stop and restart the service this often against the "
        "same devices (--restart-seconds each); counts restarts that needed no reset",
    )
    p.add_argument("--restart-seconds", type=float, default=1.0, help="canopen: each restart's run")
    p.add_argument(
        "--sched-fifo",
        type=int,
        default=0,
        help="SCHED_FIFO priority for the loop thread, the emulator and both echo ends (0 = off)",
    )
    p.add_argument(
        "--placement",
        choices=["split", "shared"],
        default="split",
        help="split (with 2+ CPUs): the loop thread and the echo client on the last CPU, the "
        "emulator (the devices, other hardware on a real bus) and the echo server on the "
        "others, as a rig's loop has a core of its own; shared: where the scheduler puts them",
    )


# ---------------------------------------------------------------------- children
def _bus(group: str, port: int) -> Any:
    import can

    return can.Bus(interface="udp_multicast", channel=group, port=port, fd=False)


def _echo_server(group: str, port: int) -> int:
    import can

    bus = _bus(group, port)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    n = 0
    try:
        while not stop:
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == ECHO_TX_ID:
                bus.send(
                    can.Message(arbitration_id=ECHO_RX_ID, data=msg.data, is_extended_id=False)
                )
                n += 1
    finally:
        bus.shutdown()
    print(json.dumps({"echoed": n}), flush=True)
    return 0


def _echo_client(group: str, port: int, seconds: float, rate_hz: float) -> int:
    import can

    from ehss_rt.loop import Histogram

    bus = _bus(group, port)
    hist = Histogram(max_us=100_000.0, bin_us=1.0)
    period = 1.0 / rate_hz
    timeout = min(0.9 * period, 0.01)
    sent = lost = 0
    perf = time.perf_counter
    time.sleep(0.2)  # let the server join the group
    t0 = perf()
    deadline = t0 + period
    end = t0 + seconds
    try:
        while deadline < end:
            while perf() < deadline - 2e-4:
                time.sleep(max(0.0, deadline - perf() - 2e-4))
            while perf() < deadline:
                pass
            seq = sent & 0xFFFFFFFF
            data = seq.to_bytes(4, "little")
            t_tx = perf()
            bus.send(can.Message(arbitration_id=ECHO_TX_ID, data=data, is_extended_id=False))
            sent += 1
            got = False
            while True:
                left = t_tx + timeout - perf()
                if left <= 0:
                    break
                msg = bus.recv(left)
                if msg is not None and msg.arbitration_id == ECHO_RX_ID and bytes(msg.data) == data:
                    hist.add((perf() - t_tx) * 1e6)
                    got = True
                    break
            lost += not got
            deadline += period
            if perf() > deadline:
                deadline = perf() + period  # re-phase like the service loop
    finally:
        bus.shutdown()
    print(
        json.dumps({"sent": sent, "lost": lost, "rtt_us": hist.summary((50.0, 99.0))}), flush=True
    )
    return 0


# ---------------------------------------------------------------------- parent
def _bench_config(
    path: str | None, group: str, port: int, fifo: int = 0, profile: str = "dbc",
    personality: str | None = None, loop_cpus: list[int] | None = None,
) -> dict[str, Any]:
    data: dict[str, Any] = {}
    if path is not None:
        data = tomllib.loads(Path(path).read_text())
    rig = data.setdefault("rig", {})
    rig["backend"] = "canopen" if profile == "canopen" else "can"
    opts = rig.setdefault("options", {})
    opts["interface"] = "udp_multicast"
    opts["channel"] = group
    opts.setdefault("bus_kwargs", {})["port"] = port
    data.setdefault("channel", {})["enabled"] = False
    if profile == "canopen" and personality:
        from ehss_rt.bench.canopen_load import personality_layout

        personality_layout(opts, personality)
    if fifo:
        data.setdefault("loop", {})["sched_fifo"] = fifo
        opts.setdefault("emulator", {})["sched_fifo"] = fifo
    if loop_cpus:  # a config's own cpu_affinity is kept
        data.setdefault("loop", {}).setdefault("cpu_affinity", loop_cpus)
    return data


def placement(kind: str) -> tuple[list[int], list[int]]:
    """(host CPUs, device CPUs) for `--placement kind`; [] = any CPU."""
    cpus = sorted(os.sched_getaffinity(0))
    if kind == "shared" or len(cpus) < 2:
        return [], []
    return cpus[-1:], cpus[:-1]


def _popen(argv: list[str], env: dict[str, str], cpus: list[int]) -> subprocess.Popen[str]:
    """A child (already wrapped in the namespace) on `cpus` ([] = any), pipes for JSON."""
    pin = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, preexec_fn=pin)


def _py() -> list[str]:
    return [sys.executable, "-m"]


def _ehss_rt() -> list[str]:
    """The `ehss-rt` command with this interpreter (works without the console script)."""
    return list(EHSS_RT)


def _wait_json(proc: subprocess.Popen[str], timeout: float, what: str) -> dict[str, Any]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise RuntimeError(
            f"{what} did not finish in {timeout:.0f} s; stderr: {err[-2000:]}"
        ) from None
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(
            f"{what} printed no JSON (exit {proc.returncode}); stderr: {err[-2000:]}"
        )
    return json.loads(lines[-1])


def _stop(proc: subprocess.Popen[str], what: str) -> dict[str, Any]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    return _wait_json(proc, 10.0, what)


def _echo(ns: PrivateNetns, env: dict[str, str], group: str, port: int, seconds: float,
          rate: float, host_cpus: list[int], dev_cpus: list[int],
          ) -> tuple[dict[str, Any], dict[str, Any]]:
    """One raw echo measurement: (the client's result, the server's)."""
    me = "ehss_rt.bench.can"
    srv = _popen(ns.cmd([*_py(), me, "echo-server", group, str(port)]), env, dev_cpus)
    try:
        cli = _popen(ns.cmd([*_py(), me, "echo-client", group, str(port), str(seconds),
                             str(rate)]), env, host_cpus)
        echo = _wait_json(cli, seconds + 30.0, "echo client")
    finally:
        echo_srv = _stop(srv, "echo server")
    return echo, echo_srv


def _stale_cause(h: dict[str, Any], rig: dict[str, Any], emu: dict[str, Any],
                 lp: dict[str, Any], rate: float, n: int) -> str:
    """Whose was a `stale` fault, from both ends' records: the emulator reads each SYNC
    its receive stamp says how late (sync_lag_max_ms: it was off the CPU that long); the
    driver counts answers received in their window but read after it (late_read: the
    service's process was late); the loop's own lateness."""
    if not h.get("fault_counts", {}).get("stale"):
        return ""
    run_ms = (n + 1) * 1e3 / rate  # a fault needs this many stale periods in a row
    lag = emu.get("sync_lag_max_ms") or 0.0
    late = lp.get("lateness_us", {}).get("max", 0.0) / 1e3
    why = []
    if lag >= run_ms - 1e3 / rate:
        why.append(f"the emulator process read a SYNC {lag:.1f} ms after it arrived "
                   f"(off the CPU; {emu.get('syncs_lagged_a_period')} SYNCs read a period "
                   "or more late)")
    if late >= run_ms - 1e3 / rate:
        why.append(f"the service loop woke up to {late:.1f} ms late")
    if rig.get("late_read"):
        why.append(f"{rig['late_read']} sensor frames arrived in their window but were "
                   "read after it (the service process late)")
    return "; ".join(why) or (f"neither end was away {run_ms:.0f} ms: sensor frames "
                              "missing or late on the bus")


def _run_bench(args: argparse.Namespace) -> dict[str, Any]:
    seconds = float(args.seconds)
    echo_s = args.echo_seconds if args.echo_seconds is not None else min(seconds, 10.0)
    group, port = UDP_MULTICAST_GROUP, args.port
    profile = getattr(args, "profile", "dbc")
    host_cpus, dev_cpus = placement(getattr(args, "placement", "split"))
    data = _bench_config(args.config, group, port, args.sched_fifo, profile,
                         getattr(args, "personality", None), host_cpus)
    from ehss_rt.config import config_from_dict

    cfg = config_from_dict(data, "bench config")  # one clear error before any process
    rate = cfg.loop.rate_hz
    with (
        tempfile.TemporaryDirectory(prefix="ehss-bench-can-") as tmp,
        PrivateNetns("ehss-bench") as ns,
    ):
        cpath = Path(tmp) / "bench.toml"
        cpath.write_text(tomli_w.dumps(data))
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "EHSS_BENCH_FIFO": str(args.sched_fifo)}
        # --- phase 1: raw echo between two processes (and again after phase 2: the floor
        # of one sitting moved by almost 2x, so a single measurement is no verdict)
        echo, echo_srv = _echo(ns, env, group, port, echo_s, rate, host_cpus, dev_cpus)
        # --- phase 2: emulator + service, the real commands
        emu = _popen(ns.cmd([*_ehss_rt(), "rig-emulator", "--config", str(cpath), "--stats"]),
                     env, dev_cpus)
        try:
            time.sleep(0.5)
            if emu.poll() is not None:
                err = emu.stderr.read() if emu.stderr is not None else ""
                raise RuntimeError(f"rig-emulator exited: {err[-2000:]}")
            def serve(run_s: float) -> subprocess.Popen[str]:
                return _popen(ns.cmd([*_ehss_rt(), "serve", "--config", str(cpath),
                                      "--activate", "--duration", str(run_s), "--json",
                                      "--no-channel"]), env, [])  # the loop: cpu_affinity

            svc = serve(seconds)
            final = _wait_json(svc, seconds + 60.0, "ehss-rt serve")
            restarts: list[dict[str, Any]] = []
            for _ in range(getattr(args, "restarts", 0) if profile == "canopen" else 0):
                time.sleep(0.6)  # past the valve's RPDO deadline: a fault would show
                again = serve(args.restart_seconds)
                restarts.append(_wait_json(again, args.restart_seconds + 60.0, "restart"))
            time.sleep(0.6)
        finally:
            emu_stats = _stop(emu, "rig-emulator")
        echo2, echo_srv2 = _echo(ns, env, group, port, echo_s, rate, host_cpus, dev_cpus)
    h = final["health"]
    rig = h["rig"]
    lp = h["loop"]
    # lost = never arrived: sensor frames missing at their deadline that did not turn up
    # later as late frames, plus SYNCs and setpoints the emulator never received
    late = rig["late"]
    lost = (
        max(0, rig["frames_missing"] - late)
        + max(0, rig["syncs"] - emu_stats["syncs"])
        + max(0, rig["setpoints_tx"] - emu_stats["setpoints"] - emu_stats["rejected"])
    )
    rtt = rig["period_rtt_us"]
    # the verdict against the faster of the two floors (the stricter one)
    raw = min(echo["rtt_us"], echo2["rtt_us"], key=lambda r: r["p50"] or math.inf)
    floors = [e["rtt_us"]["p50"] for e in (echo, echo2)]
    result: dict[str, Any] = {
        "period_rtt_us": {"p50": rtt["p50"], "p99": rtt["p99"], "max": rtt["max"]},
        "raw_echo_rtt_us": {"p50": raw["p50"], "p99": raw["p99"], "max": raw["max"]},
        "raw_echo_p50_before_after_us": floors,
        "lateness_us": lp["lateness_us"],
        "compute_us": lp["compute_us"],
        "frames_sent": rig["frames_tx"] + emu_stats["frames_tx"],
        "frames_lost": lost,
        "frames_late": late,  # arrived after response_timeout: their periods were stale
        "stale_periods": rig["stale_periods"],
        "faults": h["faults"],
        "fault_counts": h.get("fault_counts", {}),
        "periods": lp["periods"],
        "rate_hz": rate,
        "seconds": seconds,
        "echo": {"sent": echo["sent"] + echo2["sent"], "lost": echo["lost"] + echo2["lost"],
                 "echoed": echo_srv["echoed"] + echo_srv2["echoed"]},
        "driver": {
            k: rig.get(k)
            for k in (
                "syncs",
                "fresh_periods",
                "stale_periods",
                "late",
                "late_read",
                "frames_missing",
                "unknown_ids",
                "tx_errors",
            )
        },
        "emulator": {
            k: emu_stats.get(k) for k in ("syncs", "setpoints", "frames_tx", "failsafe_events",
                                          "sync_lag_max_ms", "syncs_lagged_a_period")
        },
        "stale_cause": _stale_cause(h, rig, emu_stats, lp, rate,
                                    cfg.supervisor.max_stale_periods),
        "overruns": h["overruns"],
        "tracking": final.get("tracking"),
        "transport": f"udp_multicast {group}:{port} in a private netns",
        "sched_fifo": args.sched_fifo,
        "placement": {"kind": getattr(args, "placement", "split"),
                      "loop_and_echo_client_cpus": host_cpus or "any",
                      "emulator_and_echo_server_cpus": dev_cpus or "any",
                      "loop_affinity": lp.get("rt", {}).get("affinity")},
    }
    if profile == "canopen":
        from ehss_rt.bench.canopen_load import canopen_bus_load, canopen_lifecycle

        result["profile"] = "canopen"
        result["bus_load"] = canopen_bus_load(data, rate)
        result.update(canopen_lifecycle(final, restarts, emu_stats))
    ratio = rtt["p50"] / raw["p50"] if raw["p50"] else float("inf")
    result["targets"] = {
        "period_rtt_p50_over_raw_echo_p50": round(ratio, 2),
        "rtt_ratio_limit": RTT_RATIO_LIMIT[profile],
        "rtt_ratio_ok": ratio <= RTT_RATIO_LIMIT[profile],
        "zero_lost_ok": lost == 0,
        "zero_faults_ok": h["faults"] == 0,
    }
    return result


def run(args: argparse.Namespace) -> int:
    reason = netns_unavailable_reason()
    if reason is not None:
        msg = {"error": f"bench can needs a private network namespace: {reason}"}
        print(json.dumps(msg))
        return 2
    try:
        result = _run_bench(args)
    except (RuntimeError, OSError, KeyError, ValueError) as exc:
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}))
        return 1
    if args.json:
        print(json.dumps(result))
    else:
        print(json.dumps(result, indent=2))
    return 0


def _child_main(argv: list[str]) -> int:
    kind = argv[0]
    fifo = int(os.environ.get("EHSS_BENCH_FIFO", "0"))
    if fifo:  # the echo ends get the same priority as the loop and the emulator
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
        except OSError as exc:
            print(f"echo: SCHED_FIFO {fifo} refused: {exc}", file=sys.stderr)
    if kind == "echo-server":
        return _echo_server(argv[1], int(argv[2]))
    if kind == "echo-client":
        return _echo_client(argv[1], int(argv[2]), float(argv[3]), float(argv[4]))
    raise SystemExit(f"unknown child {kind!r}")


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
