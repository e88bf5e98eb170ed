"""The CAN kinds of `ehss-rt bench faults`: the service on the CAN rig, the rig emulator in
its own process, python-can udp_multicast between them, all inside a private network
namespace the benchmark creates (only `lo`; deleted at the end, also on Ctrl-C).

The parent (`run_can`) makes the namespace and starts one child process in it
(`python -m ehss_rt.bench.faults_can SPEC`); the child runs every trial: a fresh
`ehss-rt rig-emulator` and `ehss-rt serve` process per try, a commanding client and a
telemetry subscriber on the service's host link (namespace loopback), and a bus observer:
a third python-can node on the same bus that logs every frame with its arrival time and
sends the frames a bad device would (valve EMCY, error frames).

Everything is counted on the bus, in periods = SYNC frames the service sent:
observable = the first SYNC the emulator did not answer before the next SYNC (frames
missing, late, emulator killed or frozen), or the first SYNC after an injected frame
(EMCY, bus-off); safe = the first setpoint frame with Enable = 0 (null, the valve's
defined state). `service_killed`: SIGKILL of the service while active; from the valve's
side, the time from the last setpoint the valve received to its EMCY 0x8250 (fail-safe
after its setpoint timeout), then a restarted service must come up inactive sending null
setpoints.
"""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from ehss_rt.procs import EHSS_RT, stop_process

PORTS = (7420, 7421)  # host link inside the private namespace
BUS_PORT = 45127  # udp_multicast port inside the private namespace
EMCY_DEVICE_FAULT = 0xFF00  # manufacturer-specific device fault (as the canopen valve's)
CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x040, 0x100  # linux/can/error.h (as can_rig.py)

# What is a correct detection of a fault: the fault latched, named as the table names it
# (`detection`): the code, and for rig_read the driver condition that raised it. Frames
# that stop coming are the supervisor's `stale` (after max_stale_periods tolerated: the
# one judge of freshness); a dead node is also seen by its lost heartbeat (a device
# condition of the driver), which may come first. Any other code is a wrong detection.
MISSING = ("stale",)
DEAD = (*MISSING, "rig_read (heartbeat_lost_valve)", "rig_read (heartbeat_lost_sensor)")
# kind -> (how it is injected, accepted detections (the first is the usual one), window)
CAN: dict[str, tuple[str, tuple[str, ...], str | None]] = {
    "can_position_missing": ("drop", DEAD, "max_stale_periods"),  # heartbeats dropped too
    "can_late_frames": ("delay", MISSING, "max_stale_periods"),
    "can_valve_emcy": ("emcy", ("rig_read (emcy_valve)",), None),
    "can_bus_off": ("bus_off", ("rig_read (bus_off)",), None),
    "emulator_killed": ("sigkill", DEAD, "max_stale_periods"),
    "emulator_frozen": ("sigstop", DEAD, "max_stale_periods"),
    "emulator_valve_stuck_open": ("stuck", ("velocity",), "velocity_trip"),
    "service_killed": ("service", ("valve fail-safe (EMCY 0x8250)",), "rx_timeout_s"),
}
CAN_QUICK = ("emulator_killed",)
FAULT_AT_S = 12.0  # emulator-side drop/delay/stuck start [s after its start]: room to arm
RUNAWAY_TRIP = 0.07  # [m/s] as faults.RUNAWAY_TRIP: above the trajectory, below the valve
LATE_S = 0.005  # can_late_frames: every sensor frame 5 periods late from FAULT_AT_S



def detection(code: str, message: str) -> str:
    """A latched fault as the table names it: its code, and for rig_read the driver's
    condition (the RigError's code, the first word of the message)."""
    if code != "rig_read":
        return code
    head = message.removeprefix("rig.read raised RigError: ")
    return f"rig_read ({head.split(':', 1)[0]})"


# detections the loaded machine's timing makes at 1 kHz: sensor frames missing or late
# (stale), a late period (velocity spike of the real-time plant, overruns); the CAN fuzz
# attributes its faults with these (bench/fuzz_can.py)
TIMING = ("stale", "velocity", "overruns")


def window_periods(label: str | None, cfg: Any) -> int:
    """The periods a detection tolerates before it fires (its window; 0 = at once)."""
    from ehss_drivers.options import parse_options

    opts = parse_options(cfg.rig.options)
    if label == "stale":
        return int(cfg.supervisor.max_stale_periods)
    if label is not None and label.startswith("rig_read (heartbeat_lost"):
        return round(opts.heartbeat_timeout_s / cfg.loop.period)
    return 0

def config(sched_fifo: int, rate_hz: float = 1000.0) -> dict[str, Any]:
    from ehss_drivers.options import UDP_MULTICAST_GROUP

    from ehss_rt.bench.can import _bench_config

    data = _bench_config(None, UDP_MULTICAST_GROUP, BUS_PORT, sched_fifo)
    data["channel"] = {"enabled": True, "command_port": PORTS[0], "telemetry_port": PORTS[1]}
    data["controller"] = {"name": "proposed"}
    if rate_hz < 500.0:  # the paper's DSC filters (alpha 2 ms) need dt <= alpha: at a
        # reduced rate the law of the vcan suite's reduced-rate runs (tests/vcan)
        data["controller"] = {"name": "pid", "observer_bandwidth": 40.0}
    # reject_window is in periods: keep it 1 s, as at 1 kHz (the CAN fuzz spaces its
    # below-the-limit rejects by that second)
    data["rig"]["options"]["reject_window"] = max(1, round(rate_hz))
    data["supervisor"] = {"velocity_max": 0.04}  # as the SIL kinds (faults.py)
    data.setdefault("loop", {})["rate_hz"] = rate_hz
    return data


# --lockstep (bench fuzz): the service's loop (loop time = k periods) and the emulator's
# plant (one period per SYNC) in lock-step, as the vcan suite runs (docs/testing.md,
# "Limits sized for the harness"), so that a stall of this machine moves neither the
# reference nor the piston: a period waits up to 1 s for its answers, a stale period is
# 1 s without one; overruns and the measured velocity are not judged (in lock-step a
# period's real length says nothing, and the wall-clock sample stamps inflate the
# velocity); the valve's setpoint timeout and the heartbeats 10 s. The claim's backup
# watchdog counts loop time (2 x the host link's heartbeat_timeout_s), which in lock-step
# runs up to ~3x the wall clock at 1 kHz (a bus round trip per period, >= 0.3 ms): with
# 30 s the client's heartbeats (every 7.5 s of wall time) stay ahead of it at any speed
# below 8x. No fault is then the machine's timing: every one is the frames'.
LOCKSTEP: dict[str, dict[str, Any]] = {
    "channel": {"heartbeat_timeout_s": 30.0},
    "loop": {"mode": "lockstep", "max_consecutive_overruns": 100000},
    "supervisor": {"max_stale_periods": 5, "velocity_trip": 100.0},
    "options": {"response_timeout_s": 1.0, "heartbeat_timeout_s": 10.0},
    "emulator": {"time": "lockstep", "rx_timeout_s": 10.0},
}


def lockstep(data: dict[str, Any]) -> dict[str, Any]:
    """`data` (a bench config) with the LOCKSTEP limits."""
    data["channel"].update(LOCKSTEP["channel"])
    data["loop"].update(LOCKSTEP["loop"])
    data["supervisor"].update(LOCKSTEP["supervisor"])
    opts = data["rig"]["options"]
    opts.update(LOCKSTEP["options"])
    opts.setdefault("emulator", {}).update(LOCKSTEP["emulator"])
    return data


# ---------------------------------------------------------------------- parent
def add_can_arguments(p: Any) -> None:
    """--sched-fifo, --arm-s and --rate-hz of the benches with a CAN side."""
    p.add_argument("--sched-fifo", type=int, default=50,
                   help="SCHED_FIFO priority of the service's loop (0 = off)")
    p.add_argument("--arm-s", type=float, default=1.0,
                   help="fault-free tracking that arms a try (and shows a reset worked), "
                   "in loop time [s] (> 0)")
    p.add_argument("--rate-hz", type=float, default=1000.0,
                   help="CAN side: the loop rate of the service on the CAN rig [Hz]")


def check_can_arguments(args: Any, what: str) -> None:
    if not 0.0 < args.arm_s <= 60.0:
        raise SystemExit(f"ehss-rt bench {what}: --arm-s must be in (0, 60]")
    if not 10.0 <= args.rate_hz <= 10000.0:
        raise SystemExit(f"ehss-rt bench {what}: --rate-hz must be in [10, 10000]")


def run_child(module: str, spec: dict[str, Any], what: str, timeout: float) -> Any:
    """`python -m module SPEC` inside a fresh private namespace; its last JSON line."""
    from ehss_drivers.netns import PrivateNetns, netns_unavailable_reason

    why = netns_unavailable_reason()
    if why is not None:
        raise SystemExit(f"ehss-rt bench {what}: needs a private network namespace: {why}")
    with PrivateNetns(f"ehss-{module.rsplit('.', 1)[-1].replace('_', '-')}") as ns:
        p = subprocess.run(ns.cmd([sys.executable, "-m", module, json.dumps(spec)]),
                           capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith(("[", "{"))]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"{what} failed (exit {p.returncode}): {p.stderr[-2000:]}")
    return json.loads(lines[-1])


def run_can(kinds: list[str], repeat: int, sched_fifo: int, work: Path,
            arm_s: float = 1.0, rate_hz: float = 1000.0) -> list[dict[str, Any]]:
    """All CAN kinds in one child inside a fresh private namespace; its summary rows."""
    spec = {"kinds": kinds, "repeat": repeat, "sched_fifo": sched_fifo, "work": str(work),
            "arm_s": arm_s, "rate_hz": rate_hz}
    rows: list[dict[str, Any]] = run_child("ehss_rt.bench.faults_can", spec,
                                           "faults (CAN kinds)",
                                           120 + 60 * repeat * len(kinds))
    return rows


# ---------------------------------------------------------------------- child
class Observer(threading.Thread):
    """A third node on the bus: logs (arrival time, kind, values) of every frame."""

    def __init__(self, cfg: Any) -> None:
        super().__init__(daemon=True, name="faults-can-observer")
        import can
        from ehss_drivers.frames import FrameCodec
        from ehss_drivers.options import parse_options

        opts = parse_options(cfg.rig.options)
        self.codec = FrameCodec(opts.nodes.controller, opts.nodes.valve, opts.nodes.sensor)
        self.bus = can.Bus(interface="udp_multicast", channel=opts.channel, port=BUS_PORT,
                           receive_own_messages=False)
        self.log: list[tuple[float, str, str, dict[str, float]]] = []
        self.stop_ev = threading.Event()

    def run(self) -> None:
        while not self.stop_ev.is_set():
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            t = time.monotonic()
            try:
                d = self.codec.decode(msg)
            except Exception:  # a frame we cannot decode is not ours to judge
                continue
            if d is not None:
                self.log.append((t, d.kind, d.role, dict(d.values)))

    def send(self, msg: Any) -> float:
        t = time.monotonic()
        self.bus.send(msg)
        return t

    def close(self) -> None:
        self.stop_ev.set()
        self.join(2.0)
        self.bus.shutdown()


def _periods(log: list, t0: float, t_inj: float | None, v_trip: float | None = None,
             dt: float = 0.0) -> tuple[int | None, int | None]:
    """(observable period, safe period) as indices into the SYNCs sent after t0.
    With v_trip: observable = the first period whose position frame shows the piston
    faster than v_trip (the physics' own window; counted from its end)."""
    from ehss_drivers import frames as F

    syncs: list[tuple[float, int]] = []
    answered: set[int] = set()
    xs: list[tuple[int, float]] = []  # (SYNC index, position [mm]) of answered SYNCs
    i_safe_t: float | None = None
    for t, kind, _role, v in log:
        if t < t0:
            continue
        if kind == F.SYNC:
            syncs.append((t, int(v["SyncCounter"])))
        elif kind == F.POSITION and syncs and int(v["PositionCounter"]) == syncs[-1][1]:
            answered.add(len(syncs) - 1)  # answered before the next SYNC
            xs.append((len(syncs) - 1, float(v["Position"])))
    for t, kind, _role, v in log:
        if t >= t0 and kind == F.SETPOINT and not int(v["Enable"]):
            i_safe_t = t
            break
    if i_safe_t is None or not syncs or syncs[0][0] >= i_safe_t:
        return None, None
    safe = max(i for i, (t, _) in enumerate(syncs) if t < i_safe_t)
    if v_trip is not None:
        # the run of periods faster than v_trip that ends at the safe period (a single
        # fast pair earlier is a re-phased period of the real-time plant, not the runaway)
        t_of = dict(enumerate(t for t, _ in syncs))
        fast = [j for (i, a), (j, b) in itertools.pairwise(xs) if j <= safe
                and abs(b - a) * 1e-3 > v_trip * max(dt * (j - i), t_of[j] - t_of[i])]
        obs = safe
        for j in reversed(fast):
            if j < obs - 3:  # a gap: the run ended
                break
            obs = j
    elif t_inj is not None:  # an injected frame: the first period that can see it
        obs = next((i for i, (t, _) in enumerate(syncs) if t > t_inj), safe)
    else:  # the first of the unanswered SYNCs in a row that end at the safe period (a
        # late answer under load, within the driver's late_window, earlier is no fault)
        obs = safe
        while obs > 0 and (obs - 1) not in answered:
            obs -= 1
    return obs, safe


class Trial:
    """One try: a fresh emulator + service pair, a client, a subscriber, the observer.
    `arm_s`: the fault-free tracking that arms a try (and is watched after a reset), in
    loop time (the wall clock's in real time; as fast as a lock-step loop runs)."""

    arm_s = 1.0

    def __init__(self, cfg_path: Path, cfg: Any, emu_flags: list[str], work: Path) -> None:
        self.cfg_path, self.cfg, self.work = cfg_path, cfg, work
        self.obs = Observer(cfg)
        self.obs.start()
        self.emu = self._emulator(emu_flags)
        time.sleep(0.5)
        self.svc = self._service()
        self.client: Any = None
        self.after: str | None = None
        self.tlm: Any = None

    def _emulator(self, flags: list[str]) -> subprocess.Popen[str]:
        return subprocess.Popen([*EHSS_RT, "rig-emulator", "--config", str(self.cfg_path),
                                 "--stats", *flags],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def _service(self) -> subprocess.Popen[str]:
        return subprocess.Popen([*EHSS_RT, "serve", "--config", str(self.cfg_path), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def connect(self) -> None:
        from ehss_rt.channel.client import ChannelError, Client, Telemetry

        deadline = time.monotonic() + 30.0
        while True:
            try:
                self.client = Client(f"tcp://127.0.0.1:{PORTS[0]}", timeout=2.0,
                                     name="bench-faults-can")
                self.client.status()
                break
            except ChannelError:
                self.client.close()
                if time.monotonic() > deadline or self.svc.poll() is not None:
                    raise RuntimeError("service did not answer: "
                                       + (self.svc.stderr.read() if self.svc.stderr
                                          and self.svc.poll() is not None else "")) from None
                time.sleep(0.3)
        self.client.claim()
        self.tlm = Telemetry(f"tcp://127.0.0.1:{PORTS[1]}", health=False)
        self.tlm.wait_connected(3.0)
        self._sub_stop = threading.Event()
        self._sub = threading.Thread(target=self._subscribe, daemon=True)
        self._sub.start()

    def _subscribe(self) -> None:
        while not self._sub_stop.is_set():
            self.tlm.recv(0.05)

    def track(self) -> bool:
        """reset (if faulted) -> activate -> exp-sine -> tracking arm_s, once. A refusal
        is the sequence failing (self.error); a fault latched while tracking is kept in
        self.after. Nothing is retried: a fault here is a finding, not machine load."""
        from ehss_rt.channel.client import ChannelError

        c = self.client
        try:
            if c.status()["fault"] is not None:
                c.request("reset")
            if c.status()["state"] != "active":
                c.request("activate")
            c.request("load_trajectory", spec={"name": "exp-sine"}, duration=600.0,
                      approach=True)
            c.request("start", approach=True)
        except ChannelError as exc:
            f = c.status()["fault"]
            self.error = f"{exc}; fault {f}" if f is not None else str(exc)
            return False
        st = c.status()
        if not (st["state"] == "active" and st["reference"]["mode"] == "trajectory"):
            self.error = f"after start: state {st['state']}, fault {st['fault']}"
            return False
        self.wait_loop_s(self.arm_s)
        f = c.status()["fault"]
        self.after = None if f is None else f"{f['code']}: {f['message']}"
        return True

    def arm(self, until: float | None = None) -> bool:
        """Tracking, fault-free for arm_s, before the injection: one attempt (done before
        the monotonic time `until`: a fault the emulator starts itself must find the axis
        armed). A try that is not armed is reported as such (pre_faults says why), never
        run again."""
        self.pre_faults: list[str] = []
        if until is not None and time.monotonic() + self.arm_s + 0.5 > until:
            self.pre_faults.append("not armed before the emulator's fault started")
            return False
        if self.track() and self.after is None:
            return True
        self.pre_faults.append(str(self.after or getattr(self, "error", "")))
        return False

    def wait_loop_s(self, seconds: float, timeout: float | None = None) -> None:
        """Until the service's loop time has advanced by `seconds`, at most `timeout` of
        wall time (default 10 x seconds + 5 s: a stalled loop ends the wait, and what
        follows reads its state)."""
        c = self.client
        end_t = float(c.status()["t"]) + seconds
        deadline = time.monotonic() + (10.0 * seconds + 5.0 if timeout is None else timeout)
        while float(c.status()["t"]) < end_t and time.monotonic() < deadline:
            time.sleep(0.01)

    def wait_answering(self, t: float, timeout: float = 20.0) -> bool:
        """Until the emulator answers SYNCs again (position frames after t)."""
        from ehss_drivers import frames as F

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(e[0] > t and e[1] == F.POSITION for e in self.obs.log[-50:]):
                time.sleep(0.1)
                return True
            time.sleep(0.05)
        return False

    def wait_clear(self, timeout: float = 5.0) -> list[str]:
        """Until the driver reports no condition (e.g. the rejects of a restarted node's
        first frames age out of reject_window), as an operator reading health would."""
        deadline = time.monotonic() + timeout
        cond: list[str] = []
        while time.monotonic() < deadline:
            cond = list(self.client.health().get("rig", {}).get("conditions", []))
            if not cond:
                break
            time.sleep(0.1)
        self.wait_loop_s(0.3)  # the velocity estimate past the step of a restarted plant
        return cond

    def fault_code(self, timeout: float = 3.0) -> str | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            f = self.client.status()["fault"]
            if f is not None:
                self.message = str(f["message"])
                return str(f["code"])
            time.sleep(0.02)
        return None

    def close(self) -> dict[str, Any]:
        if self.tlm is not None:
            self._sub_stop.set()
            self._sub.join(2.0)
            self.tlm.close()
        if self.client is not None:
            self.client.close()
        tails = {}
        for name, p in (("service", self.svc), ("emulator", self.emu)):
            _, err = stop_process(p)
            if p.returncode not in (0, -15):
                tails[name] = f"exit {p.returncode}: {err[-300:]}"
        self.obs.close()
        return tails


def can_trial(kind: str, cfg_path: Path, cfg: Any, work: Path) -> dict[str, Any]:
    how, accepted, window = CAN[kind]
    flags = {"drop": ["--drop", "1.0", "--faults-after-s", str(FAULT_AT_S)],
             "delay": ["--delay-s", str(LATE_S), "--faults-after-s", str(FAULT_AT_S)]}
    flags["stuck"] = ["--stuck-u", "10", "--faults-after-s", str(FAULT_AT_S)]
    if how == "stuck":  # the tight trip as the SIL kind's (faults.RUNAWAY_TRIP), this kind only
        cfg_path = cfg_path.with_name("faults-can-runaway.toml")
    tr = Trial(cfg_path, cfg, flags.get(how, []), work)
    t_start = time.monotonic()
    try:
        tr.connect()
        timed = how in ("drop", "delay", "stuck")  # the emulator starts these itself
        ok = tr.arm(until=t_start + FAULT_AT_S - 0.5 if timed else None)
        lost0 = tr.tlm.lost
        t0 = time.monotonic() - 0.3  # the bus log from here: the axis tracking
        t_inj: float | None = None
        if how in ("drop", "delay", "stuck"):  # the emulator starts the fault itself
            time.sleep(max(0.0, t_start + FAULT_AT_S - time.monotonic()))
        elif how == "sigkill":
            tr.emu.send_signal(signal.SIGKILL)
        elif how == "sigstop":
            tr.emu.send_signal(signal.SIGSTOP)
        elif how == "emcy":
            t_inj = tr.obs.send(tr.obs.codec.emcy("valve", EMCY_DEVICE_FAULT, 0x81))
        elif how == "bus_off":
            import can

            t_inj = tr.obs.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                            is_extended_id=False, data=bytes(8)))
        code = tr.fault_code()
        latched = None if code is None else detection(code, tr.message)
        time.sleep(0.3)
        v_trip = RUNAWAY_TRIP if how == "stuck" else None
        obs, safe = _periods(list(tr.obs.log), t0, t_inj, v_trip, cfg.loop.period)
        # the rig repaired, as an operator would, then reset -> activate -> tracking
        if how == "sigstop":
            t_cont = time.monotonic()
            tr.emu.send_signal(signal.SIGCONT)
            tr.wait_answering(t_cont)
            time.sleep(0.3)  # its backlog read, its fail-safe re-armed by the null setpoints
        elif how in ("sigkill", "drop", "delay", "stuck"):  # a new emulator: piston at y0
            if tr.emu.poll() is None:
                tr.emu.kill()
            tr.emu.communicate(timeout=10)
            t_new = time.monotonic()
            tr.emu = tr._emulator([])
            tr.wait_answering(t_new)
        elif how == "emcy":
            tr.obs.send(tr.obs.codec.emcy("valve", 0x0000))
        elif how == "bus_off":
            import can

            tr.obs.send(can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True,
                                    is_extended_id=False, data=bytes(8)))
        cond = tr.wait_clear()
        reset_ok = tr.track()
        after = tr.after if reset_ok else None
        lost = tr.tlm.lost - lost0
    finally:
        tr.close()
    w = window_periods(latched, cfg) if window == "max_stale_periods" else 0
    frm = None if obs is None or safe is None else safe - obs
    return {"tracking_before": ok, "pre_faults": tr.pre_faults, "expected": accepted[0],
            "accepted": list(accepted), "latched": latched, "window_periods": w,
            "message": getattr(tr, "message", None),
            "from_observable": frm, "after_window": None if frm is None else max(0, frm - w),
            "reset_ok": reset_ok, "reset_error": None if reset_ok
            else f"{getattr(tr, 'error', '')}; rig conditions before reset: {cond}",
            "fault_in_1s_after_reset": after,
            "lost": lost, "blackbox_file": None}


def service_killed_trial(cfg_path: Path, cfg: Any, work: Path) -> dict[str, Any]:
    """SIGKILL of the service while active; the valve's fail-safe timed from the bus."""
    from ehss_drivers import frames as F
    from ehss_drivers.options import parse_options

    eopts = parse_options(cfg.rig.options).emulator
    rx = eopts.get("rx_timeout_s") or max(0.05, 10 * cfg.loop.period)
    tr = Trial(cfg_path, cfg, [], work)
    try:
        tr.connect()
        ok = tr.arm()
        t_kill = time.monotonic()
        tr.svc.send_signal(signal.SIGKILL)
        tr.svc.communicate(timeout=10)
        tr.client.close()
        tr.client = None
        tr._sub_stop.set()
        tr._sub.join(2.0)
        tr.tlm.close()
        tr.tlm = None
        time.sleep(0.5)
        log = list(tr.obs.log)
        last_sp = max((t for t, k, _r, _v in log if k == F.SETPOINT and t <= t_kill + 0.05),
                      default=None)
        emcy = next((t for t, k, r, v in log if k == F.EMCY and r == "valve" and t > t_kill
                     and int(v["ErrorCode"]) == 0x8250), None)
        failsafe_ms = None if last_sp is None or emcy is None else (emcy - last_sp) * 1e3
        # a restarted service: inactive, null setpoints only, the valve re-armed by them
        t_restart = time.monotonic()
        tr.svc = tr._service()
        tr.connect()
        st = tr.client.status()
        time.sleep(0.5)
        log = [e for e in tr.obs.log if e[0] > t_restart]
        sps = [v for _t, k, _r, v in log if k == F.SETPOINT]
        null_only = bool(sps) and all(not int(v["Enable"]) for v in sps)
        rearmed = any(k == F.EMCY and r == "valve" and int(v["ErrorCode"]) == 0
                      for _t, k, r, v in log)
        inactive = st["state"] == "inactive"
        reset_ok = tr.track()
        if not (inactive and null_only):
            tr.error = (f"restarted service: state {st['state']}, fault {st['fault']}, "
                        f"{len(sps)} setpoints, null only: {null_only}")
        after = tr.after if reset_ok else None
    finally:
        tr.close()
    return {"tracking_before": ok, "pre_faults": tr.pre_faults,
            "expected": CAN["service_killed"][1][0],
            "accepted": list(CAN["service_killed"][1]),
            "fault_in_1s_after_reset": after,
            "latched": "valve fail-safe (EMCY 0x8250)" if emcy is not None else None,
            "window_periods": round(rx / cfg.loop.period),
            "failsafe_ms": None if failsafe_ms is None else round(failsafe_ms, 1),
            "rx_timeout_ms": rx * 1e3,
            "from_observable": None if failsafe_ms is None
            else round(failsafe_ms * 1e-3 / cfg.loop.period),
            "after_window": None if failsafe_ms is None
            else max(0, round((failsafe_ms * 1e-3 - rx) / cfg.loop.period)),
            "restart_inactive": inactive, "restart_null_setpoints": null_only,
            "valve_rearmed_by_null": rearmed,
            "reset_ok": reset_ok and inactive and null_only,
            "reset_error": None if reset_ok and inactive and null_only
            else getattr(tr, "error", ""),
            "lost": 0, "blackbox_file": None}


def write_config(spec: dict[str, Any], name: str) -> tuple[Path, Any, dict[str, Any]]:
    """The trials' config, validated once and written to the work directory."""
    import tomli_w

    from ehss_rt.config import config_from_dict

    data = config(spec["sched_fifo"], float(spec.get("rate_hz", 1000.0)))
    if spec.get("lockstep"):
        data = lockstep(data)
    cfg = config_from_dict(data, f"bench {name} config")
    cfg_path = Path(spec["work"]) / f"{name}.toml"
    cfg_path.write_text(tomli_w.dumps(data))
    return cfg_path, cfg, data


def child(spec: dict[str, Any]) -> int:
    import tomli_w

    Trial.arm_s = float(spec.get("arm_s", 1.0))
    from ehss_rt.bench.faults import summarise

    work = Path(spec["work"])
    cfg_path, cfg, data = write_config(spec, "faults-can")
    data["supervisor"]["velocity_trip"] = RUNAWAY_TRIP
    cfg_path.with_name("faults-can-runaway.toml").write_text(tomli_w.dumps(data))
    rows = []
    for kind in spec["kinds"]:
        tries = []
        for _ in range(spec["repeat"]):
            try:
                if kind == "service_killed":
                    tries.append(service_killed_trial(cfg_path, cfg, work))
                else:
                    tries.append(can_trial(kind, cfg_path, cfg, work))
            except Exception as exc:  # a try that broke is a finding: reported, not hidden
                tries.append({"tracking_before": False, "expected": CAN[kind][1][0],
                              "accepted": list(CAN[kind][1]),
                              "latched": None, "window_periods": 0, "from_observable": None,
                              "after_window": None, "failsafe_ms": None, "rx_timeout_ms": None,
                              "restart_inactive": False, "restart_null_setpoints": False,
                              "reset_ok": False, "reset_error": f"trial failed: {exc!r}",
                              "lost": 0, "blackbox_file": None})
        # only tries whose axis was armed (tracking, fault-free for 1 s) before the
        # injection are fault trials; the others are counted (load-made faults) apart
        armed = [t for t in tries if t["tracking_before"]] or tries
        window = CAN[kind][2]
        row = summarise(kind, armed, window)
        row["tries_run"] = len(tries)
        row["path"] = "can (netns udp_multicast)"
        row["tracking_before"] = sum(bool(t["tracking_before"]) for t in tries)
        row["load_faults_before_injection"] = [f for t in tries for f in t.get("pre_faults", [])]
        tries = armed
        row["messages"] = sorted({str(t.get("message")) for t in tries
                                  if t.get("latched") not in t["accepted"]})
        row["faults_in_1s_after_reset"] = [t["fault_in_1s_after_reset"] for t in tries
                                           if t.get("fault_in_1s_after_reset")]
        row["reset_errors"] = sorted({str(t["reset_error"]) for t in tries
                                      if not t["reset_ok"]})
        if kind == "service_killed":
            fs = [t["failsafe_ms"] for t in tries if t["failsafe_ms"] is not None]
            row["failsafe_ms_p50"] = sorted(fs)[len(fs) // 2] if fs else None
            row["failsafe_ms_max"] = max(fs) if fs else None
            row["rx_timeout_ms"] = tries[0]["rx_timeout_ms"]
            row["restart_inactive_null"] = sum(
                bool(t["restart_inactive"] and t["restart_null_setpoints"]) for t in tries)
        rows.append(row)
    print(json.dumps(rows), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(child(json.loads(sys.argv[1])))
