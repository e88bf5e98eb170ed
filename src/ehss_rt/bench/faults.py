"""`ehss-rt bench faults [--repeat N] [--kinds a,b] [--json]`: the fault matrix.

The service runs in real time on the simulated rig with its real host link, the axis
tracking exp-sine with the proposed controller, a telemetry subscriber on the link
counting every sample, and the black box on. Each fault is injected through a real seam
while the axis tracks:

- the simulated rig's fault injection (ehss_sim.sim_rig_faults): a frozen position with
  its counter advancing, missing samples, NaN, position and pressure out of range, a
  read that raises, rig status bits, a stuck-open spool, a stalled read (overruns), a
  spool stuck part-open that drives the piston to the stroke limit (the stroke guard);
- the host link's `set_gains` (through Service.call, as a client's): an absurd
  adaptation rate gamma_i = 1e4 that makes the proposed law's weights blow up
  (controller_diverged: the supervisor's weight_max check; the service's measured gain
  maxima, which would refuse it, are switched off for this bench);
- real processes: the commanding host app (`ehss-host run`, its own process) killed
  with SIGKILL and frozen with SIGSTOP mid-run;
- each config section invalid at start (`ehss-rt serve` as a process).

Measured per kind from the telemetry ring and the rig: the period the fault became
observable (the rig's first faulty sample; for the host app, its last message), the
detection window where detection needs one (`max_stale_periods`, the frozen-sensor
window, `max_consecutive_overruns`, the heartbeat timeout, the velocity reaching
`velocity_trip`, the weights' growth from the set_gains to the fault (the check runs on
every period's own weights), the piston's travel to the stroke limit), the period the
valve output is safe (null: u = 0 with enable off; or the closed-loop hold), periods to
safe counted from the end of that window, the fault code latched, telemetry samples lost
on the link, the black-box file, and that reset -> activate -> tracking works again.
Targets: safe within 3 periods after the window; reset works every time; 0 samples lost.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from ehss_rt.controllers.gains import numeric_gains
from ehss_rt.procs import EHSS_HOST as HOST
from ehss_rt.procs import EHSS_RT
from ehss_rt.telemetry import (
    CONTROLLER_INDEX,
    FAULT,
    FAULT_CODES,
    RING_CAPACITY,
    STATE_NAMES,
)

# kind -> (SimFault kind, value, expected code, detection window name)
SIL = {
    "position_frozen": ("freeze", 0.0, "frozen_sensor", "frozen_window"),
    "position_missing": ("missing", 0.0, "stale", "max_stale_periods"),
    "position_nan": ("nan", 0.0, "nonfinite_measurement", None),
    "position_out_of_range": ("x_range", 0.5, "out_of_range", None),
    "pressure_out_of_range": ("p_range", 30e6, "out_of_range", None),
    "rig_read_raises": ("read_error", 0.0, "rig_read", None),
    "rig_status_bits": ("status", 4.0, "rig_status", None),
    "valve_stuck_open": ("stuck_valve", 10.0, "velocity", "velocity_trip"),
    "overrun_burst": ("slow", 0.0025, "overruns", "max_consecutive_overruns"),
    # the host link's set_gains with an absurd adaptation rate gamma_i (inside the schema,
    # <= 1e4; above the measured maximum 160, which this bench's service has switched off)
    "controller_diverged": ("set_gains", 1e4, "controller_diverged", "weights_growth"),
    # a spool stuck at 6 V (57 mm/s: below velocity_trip) drives the piston to the stroke
    "stroke_limit_approached": ("stuck_valve", 6.0, "out_of_range", "stroke_travel"),
}
PROCESS = ("host_app_killed", "host_app_frozen")
CONFIG_SECTIONS = {  # one invalid key per section, and the key the message must name
    "rig": ("[rig]\nbackend = \"nope\"\n", "rig.backend"),
    "plant": ("[plant]\nbeta_e = -1.0\n", "plant.beta_e"),
    "nominal": ("[nominal]\nm = 0.0\n", "nominal.m"),
    "disturbance": ("[disturbance]\nF_freq = \"x\"\n", "disturbance.F_freq"),
    "sensor": ("[sensor]\nx_quant = -1.0\n", "sensor.x_quant"),
    "controller": ("[controller]\nname = \"nope\"\n", "controller.name"),
    "reference": ("[reference]\nname = 42\n", "reference.name"),
    "loop": ("[loop]\nrate_hz = 0\n", "loop.rate_hz"),
    "supervisor": ("[supervisor]\nstroke_min = 0.2\n", "supervisor"),
    "channel": ("[channel]\ncommand_port = 70000\n", "channel.command_port"),
    "blackbox": ("[blackbox]\npre_s = -1\n", "blackbox.pre_s"),
}
# trajectories slower than the valve's top speed (95 mm/s at 10 V), so that a velocity_trip
# between the two catches a runaway before the stroke end (set for that kind only: a
# late period on a loaded machine makes real velocity spikes of the simulated plant)
FAULTS_SUPERVISOR = {"velocity_max": 0.04}
REST_S = 0.05  # [s] the axis at rest: moved < start_tolerance_m / 10 over this
WAIT_S = {"keeping_time": 5.0, "at_rest": 2.0}  # [s] track()'s longest waits
RUNAWAY_TRIP = 0.07  # [m/s] velocity_trip during the valve_stuck_open trials
QUICK = ("position_frozen", "position_nan", "controller_diverged", "host_app_killed")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ehss_rt.bench.faults_can import add_can_arguments

    p.add_argument("--repeat", type=int, default=3, help="tries per kind (>= 1)")
    add_can_arguments(p)
    p.add_argument("--kinds", default="all",
                   help="comma list of kinds, 'quick', 'can', 'can-quick' or 'all' "
                   "(see the module doc and bench/faults_can.py)")


def _kinds(arg: str) -> list[str]:
    from ehss_rt.bench.faults_can import CAN, CAN_QUICK  # the CAN kinds

    every = [*SIL, *PROCESS, "config_invalid", *CAN]
    if arg == "all":
        return every
    if arg == "quick":
        return list(QUICK)
    if arg in ("can", "can-quick"):
        return list(CAN) if arg == "can" else list(CAN_QUICK)
    ks = [k for k in arg.split(",") if k]
    bad = sorted(set(ks) - set(every))
    if bad or not ks:
        raise SystemExit(f"ehss-rt bench faults: unknown kinds {bad}; known: {every}")
    return ks


class _Counter(threading.Thread):
    """A telemetry subscriber on the real link, counting lost samples."""

    def __init__(self, endpoint: str) -> None:
        super().__init__(daemon=True, name="bench-faults-sub")
        from ehss_rt.channel.client import Telemetry

        self.tlm = Telemetry(endpoint, health=False)
        self.stop_ev = threading.Event()

    def run(self) -> None:
        while not self.stop_ev.is_set():
            self.tlm.recv(0.05)
        self.tlm.close()


class Rig:
    """One real-time Service + host link + black box + subscriber, reused across trials."""

    def __init__(self, workdir: Path, sched_fifo: int = 50,
                 supervisor: dict[str, Any] | None = None,
                 measured_gain_bounds: bool = True,
                 loop_cpus: list[int] | None = None,
                 ring_capacity: int = RING_CAPACITY, arm_s: float = 1.0) -> None:
        from ehss_sim.sim_rig import SimRig

        from ehss_rt.blackbox import BlackBox
        from ehss_rt.channel.server import ChannelServer
        from ehss_rt.config import config_from_dict
        from ehss_rt.service import Service

        self.cfg = config_from_dict({
            "controller": {"name": "proposed", "measured_gain_bounds": measured_gain_bounds},
            "channel": {"command_port": 0, "telemetry_port": 0},
            # as on a rig (deploy/README.md): the loop under SCHED_FIFO, so that on this
            # shared, loaded machine only the injected stall latches `overruns`
            "loop": {"sched_fifo": sched_fifo, "gc": "freeze", "cpu_affinity": loop_cpus or []},
            "supervisor": supervisor if supervisor is not None else FAULTS_SUPERVISOR,
            "blackbox": {"dir": str(workdir / "blackbox"), "max_files": 1000},
        })
        self.rig = SimRig.from_config(self.cfg)
        self.svc = Service(self.cfg, self.rig, telemetry_capacity=ring_capacity)
        self.svc.start()
        self.srv = ChannelServer(self.svc, self.cfg.channel)
        self.srv.start()
        self.box = BlackBox(self.svc, self.cfg.blackbox)
        self.box.start()
        self.sub = _Counter(self.srv.telemetry_endpoint)
        self.sub.tlm.wait_connected(3.0)  # before its thread owns the socket
        self.sub.start()
        self.dt = self.svc.period
        self.last_error = ""
        # track()'s bounded waits [s] for the loop keeping time and the axis at rest
        self.waits: dict[str, list[float]] = {"keeping_time": [], "at_rest": []}
        self.work = workdir
        self.arm_s = arm_s  # [s] the tracking track() watches

    def close(self) -> None:
        self.sub.stop_ev.set()
        self.sub.join(2.0)
        self.srv.stop()
        self.svc.stop()
        self.box.stop()

    def track(self) -> bool:
        """reset (if faulted) -> activate -> exp-sine -> tracking arm_s; True if it works.
        Nothing is retried: a refusal is the sequence failing (last_error)."""
        from ehss_rt.service import ServiceError

        svc = self.svc
        try:
            x = svc.status()["x"]
            sc = self.cfg.supervisor
            if not sc.stroke_min <= x <= sc.stroke_max:
                # a runaway left the piston at an end stop: the operator moves it back
                # (here: the simulated plant is put back at 0) before the reset, as on a
                # rig (reset there would latch out_of_range again at once)
                self.rig.plant.reset(0.0)
                svc.wait_periods(50)
            if STATE_NAMES[svc.sup.state] == "fault":
                svc.call("reset")
            if STATE_NAMES[svc.sup.state] != "active":
                # activation is refused while the loop is not keeping time (docs/testing.md
                # "the activation gate"); on a loaded machine a stall can have just ended a
                # run of overruns: wait, bounded and reported, for a window kept
                t0 = time.monotonic()
                svc.wait_keeping_time(WAIT_S["keeping_time"])
                self.waits["keeping_time"].append(time.monotonic() - t0)
                svc.call("activate")
            elif svc.status()["reference"]["mode"] != "hold":
                svc.call("stop")  # the previous try's trajectory: hold where it is
            svc.call("load_trajectory", {"spec": {"name": "exp-sine"}, "duration": 600.0,
                                         "approach": True})
            # an approach is planned from the axis at rest (reference/approach.py); just
            # after activation or a stop the piston still moves (measured: 0.9 mm between
            # the plan and the loop's check), so start waits, bounded and reported, for
            # the axis at rest
            self.waits["at_rest"].append(self.wait_at_rest())
            svc.call("start", {"approach": True})
        except ServiceError as exc:
            self.last_error = str(exc)
            return False
        time.sleep(self.arm_s)
        st = svc.status()
        last = svc.telemetry.last() or {}
        return (st["state"] == "active" and st["reference"]["mode"] == "trajectory"
                and abs(last.get("e", 1.0)) < 2e-3)

    def wait_at_rest(self, timeout: float = WAIT_S["at_rest"]) -> float:
        """Until the measured position has moved less than a tenth of start_tolerance_m
        over the last REST_S; the time waited [s] (timeout: waited in vain)."""
        svc, t0 = self.svc, time.monotonic()
        n = max(2, round(REST_S / self.dt))
        tol = 0.1 * self.cfg.supervisor.start_tolerance_m
        while time.monotonic() - t0 < timeout:
            xs = self.ring(svc.telemetry.head - n, svc.telemetry.head)["x"]
            if len(xs) >= n and max(xs) - min(xs) < tol:
                break
            time.sleep(0.01)
        return time.monotonic() - t0

    def ring(self, lo: int, hi: int) -> dict[str, list]:
        cols, _ = self.svc.telemetry.read(lo, hi - lo)
        return cols


def _safe(cols: dict[str, list], i: int) -> bool:
    """Sample i is at the safe output: null (u = 0 in fault) or the closed-loop hold."""
    if cols["state"][i] != FAULT:
        return False
    return cols["u"][i] == 0.0 or cols["controller"][i] == CONTROLLER_INDEX["hold"]


def sil_trial(r: Rig, kind: str) -> dict[str, Any]:
    fk, value, code, window = SIL[kind]
    sup = r.svc.sup
    ok = r.track()
    lost0, files0, faults0 = r.sub.tlm.lost, len(r.box.written), sup.faults
    trip0 = sup.cfg.velocity_trip
    if kind == "valve_stuck_open":  # a plain float the loop reads each period
        sup.cfg.velocity_trip = RUNAWAY_TRIP
    f = None
    if fk == "set_gains":  # the real seam of a client's set_gains
        gains0 = numeric_gains(r.svc.core.slot.ctrl.gains)
        k_inj = r.svc.k
        r.svc.call("set_gains", {"controller": "proposed",
                                 "gains": {f"gamma{i}": value for i in (1, 2, 3)}})
    else:
        f = r.rig.inject(fk, value)
    deadline = time.monotonic() + 5.0
    while sup.faults == faults0 and time.monotonic() < deadline:
        time.sleep(0.001)
    time.sleep(0.1)
    r.rig.clear_faults()
    sup.cfg.velocity_trip = trip0
    if f is None:  # the operator puts the gains back before the reset
        r.svc.call("set_gains", {"controller": "proposed", "gains": gains0})
    k_obs = f.first_read if f is not None else k_inj
    cols = r.ring(k_obs - 1, k_obs + 5000)
    seq = cols["seq"]
    base = seq[0] if seq else k_obs
    i_obs = k_obs - base
    n = len(seq)
    # the detection window: where detection needs one, its end (in periods)
    w = 0
    if window == "max_stale_periods":
        w = r.cfg.supervisor.max_stale_periods
    elif window == "frozen_window":
        w = round(r.cfg.supervisor.frozen_window_s / r.dt)
    elif window == "max_consecutive_overruns":
        w = r.cfg.loop.max_consecutive_overruns
    elif window == "velocity_trip":  # the physics: until the piston is that fast
        vt = RUNAWAY_TRIP
        # dx/dt over the samples' read times, as the supervisor's (rig timestamps): the
        # loop time plus the wake-up lateness (over loop times alone a late period reads
        # fast, and the window ended up to 6 periods before the supervisor could see it)
        ts = [t + lt * 1e-6 for t, lt in zip(cols["t"], cols["lateness_us"], strict=True)]
        xs = cols["x"]
        w = next((j - i_obs for j in range(i_obs + 1, n)
                  if abs(xs[j] - xs[j - 1]) > vt * (ts[j] - ts[j - 1])), 0)
    elif window == "stroke_travel":  # until the measured x is beyond the stroke guard
        lo, hi = sup.x_lo, sup.x_hi
        w = next((j - i_obs for j in range(i_obs, n) if not lo <= cols["x"][j] <= hi), 0)
    i_latch = next((j for j in range(i_obs, n) if cols["fault"][j]), None)
    if window == "weights_growth" and i_latch is not None:
        w = i_latch - i_obs
    i_safe = next((j for j in range(i_obs, n) if _safe(cols, j)), None)
    latched = FAULT_CODES[cols["fault"][i_latch]] if i_latch is not None else None
    # the black box writes its file after the post-fault second
    deadline = time.monotonic() + r.cfg.blackbox.post_s + 10.0
    while len(r.box.written) == files0 and time.monotonic() < deadline:
        time.sleep(0.05)
    reset_ok = r.track()
    return {
        "tracking_before": ok, "expected": code, "latched": latched,
        "window_periods": w,
        "from_observable": None if i_safe is None else i_safe - i_obs,
        "after_window": None if i_safe is None else max(0, i_safe - i_obs - w),
        "reset_ok": reset_ok, "reset_error": None if reset_ok else r.last_error,
        "lost": r.sub.tlm.lost - lost0,
        "blackbox_file": len(r.box.written) > files0,
    }


def host_trial(r: Rig, kind: str) -> dict[str, Any]:
    """The commanding host app (a real `ehss-host run` process) killed or frozen."""
    ep = ["--command", r.srv.command_endpoint, "--telemetry", r.srv.telemetry_endpoint]
    svc = r.svc
    if STATE_NAMES[svc.sup.state] == "fault":
        svc.call("reset")
    if STATE_NAMES[svc.sup.state] == "active":
        svc.call("deactivate")
    lost0 = r.sub.tlm.lost
    log = open(r.work / f"{kind}.log", "w")  # noqa: SIM115 (closed below)
    p = subprocess.Popen([*HOST, "run", "--reference", "exp-sine", "--controller", "proposed",
                          "--duration", "60", "--approach", "--quiet", *ep],
                         stdout=log, stderr=log)
    k_sig = k_hold = None
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            st = svc.status()
            if st["state"] == "active" and st["reference"]["mode"] == "trajectory":
                break
            time.sleep(0.02)
        time.sleep(0.5)
        k_sig = svc.k
        p.send_signal(signal.SIGKILL if kind == "host_app_killed" else signal.SIGSTOP)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            if svc.status()["reference"]["mode"] == "hold":
                k_hold = svc.k
                break
            time.sleep(0.0005)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)
            p.kill()
        p.wait(10)
        log.close()
    w = round(r.cfg.channel.heartbeat_timeout_s / r.dt)
    st = svc.status()
    after = None if k_hold is None else max(0, k_hold - k_sig - w)
    reset_ok = r.track()
    return {"tracking_before": k_sig is not None, "expected": "claim lost -> hold",
            "latched": None if k_hold is None else "hold (claim lost; not a latched fault)",
            "window_periods": w,
            "from_observable": None if k_hold is None else k_hold - k_sig,
            "after_window": after, "reset_ok": reset_ok and st["state"] == "active",
            "reset_error": None if reset_ok else r.last_error,
            "host_log": (r.work / f"{kind}.log").read_text()[-300:],
            "lost": r.sub.tlm.lost - lost0, "blackbox_file": None}


def config_trials(workdir: Path) -> list[dict[str, Any]]:
    out = []
    for section, (toml, key) in CONFIG_SECTIONS.items():
        p = workdir / f"bad-{section}.toml"
        p.write_text(toml + "[channel]\ncommand_port = 0\ntelemetry_port = 0\n"
                     if section != "channel" else toml)
        r = subprocess.run([*EHSS_RT, "serve", "--config", str(p), "--duration", "0.2"],
                           capture_output=True, text=True, timeout=60)
        out.append({"section": section, "exit": r.returncode,
                    "refused": r.returncode == 2 and key in r.stderr,
                    "message": r.stderr.strip().splitlines()[-1] if r.stderr else ""})
    return out


def _p50(v: list[int]) -> int | None:
    return sorted(v)[len(v) // 2] if v else None


def summarise(kind: str, tries: list[dict[str, Any]], window: str | None) -> dict[str, Any]:
    safe = [t["after_window"] for t in tries if t["after_window"] is not None]
    obs = [t["from_observable"] for t in tries if t["from_observable"] is not None]
    return {
        "kind": kind, "path": "sil" if kind in SIL else "process",
        "detected_by": sorted({str(t["latched"]) for t in tries}),
        "expected": tries[0]["expected"], "window": window,
        "window_periods": max(t["window_periods"] for t in tries),
        "periods_to_safe_p50": _p50(safe), "periods_to_safe_max": max(safe) if safe else None,
        "from_observable_p50": _p50(obs), "from_observable_max": max(obs) if obs else None,
        "safe_every_time": len(safe) == len(tries),
        "accepted": tries[0].get("accepted", [tries[0]["expected"]]),
        "latched_every_time": all(
            t["latched"] in t.get("accepted", [t["expected"]]) for t in tries),
        "reset_ok": sum(bool(t["reset_ok"]) for t in tries), "tries": len(tries),
        "samples_lost": sum(t["lost"] for t in tries),
        "blackbox_files": None if tries[0]["blackbox_file"] is None
        else sum(bool(t["blackbox_file"]) for t in tries),
    }


def run(args: argparse.Namespace) -> int:
    if args.repeat < 1:
        raise SystemExit("ehss-rt bench faults: --repeat must be >= 1")
    from ehss_rt.bench.faults_can import check_can_arguments

    check_can_arguments(args, "faults")
    from ehss_rt.bench.faults_can import CAN, run_can

    kinds = _kinds(args.kinds)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    config_rows: list[dict[str, Any]] = []
    waits: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="ehss-faults-") as tmp:
        work = Path(tmp)
        need = any(k in SIL or k in PROCESS for k in kinds)
        # the measured gain maxima off: they would refuse controller_diverged's set_gains
        # (gamma_i = 1e4 > 160); this bench measures the divergence check behind them
        r = Rig(work, args.sched_fifo, measured_gain_bounds=False,
                arm_s=args.arm_s) if need else None
        try:
            for kind in kinds:
                if kind == "config_invalid":
                    config_rows = config_trials(work)
                    continue
                if kind in CAN:  # in their own private namespace, after the SIL kinds
                    continue
                assert r is not None
                trial = sil_trial if kind in SIL else host_trial
                tries = [trial(r, kind) for _ in range(args.repeat)]
                window = SIL[kind][3] if kind in SIL else "heartbeat_timeout_s"
                rows.append(summarise(kind, tries, window))
        finally:
            if r is not None:
                waits = r.waits
                r.close()
        can_kinds = [k for k in kinds if k in CAN]
        can_skipped = None
        if can_kinds and args.kinds == "all":  # all: the CAN rows where they can run
            from ehss_drivers.netns import netns_unavailable_reason

            can_skipped = netns_unavailable_reason()
        if can_kinds and can_skipped is None:
            rows += run_can(can_kinds, args.repeat, args.sched_fifo, work, args.arm_s,
                            args.rate_hz)
    out = {
        "repeat": args.repeat, "rows": rows, "config_invalid": config_rows,
        "targets": {
            "safe_within_3_after_window": all(
                x["periods_to_safe_max"] is not None and x["periods_to_safe_max"] <= 3
                for x in rows),
            "reset_every_time": all(x["reset_ok"] == x["tries"] for x in rows),
            "samples_lost": sum(x["samples_lost"] for x in rows),
            "config_refused": all(c["refused"] for c in config_rows),
        },
        # track()'s bounded waits before activate and start: n, longest [s], in vain
        "waits": {k: {"n": len(v), "max_s": round(max(v, default=0.0), 3),
                      "in_vain": sum(w >= WAIT_S[k] for w in v)} for k, v in waits.items()},
        "cpu_count": os.cpu_count(), "wall_s": round(time.perf_counter() - t0, 1),
    }
    if can_skipped is not None:
        out["can_skipped"] = f"no private network namespace: {can_skipped}"
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0
