"""The CAN side of `ehss-rt bench fuzz --can-frames N`: random and mutated frames onto the
bus, into the CanRig driver of a running service whose axis tracks.

As the CAN kinds of the fault matrix (faults_can.py): `ehss-rt serve` on the CAN rig and
`ehss-rt rig-emulator` in their own processes, python-can udp_multicast between them,
inside a private network namespace the benchmark makes; the fuzzer is a third node on
that bus (faults_can.Observer). Each frame is sent in a class whose consequence the
protocol (deploy/README.md, "The cycle") fixes, and the run checks it:

- ignore (N frames, while tracking): unknown standard IDs anywhere, unknown node IDs in
  our COB-ID ranges (0x080.., 0x180.., 0x200.., 0x280.., 0x380.., 0x700..), extended and
  remote frames on our IDs, heartbeats operational / pre-operational, EMCY 0x0000 ->
  0 faults. Not sent: SYNC or setpoints from another master: the driver ignores them,
  but the valve would act on them (deploy/README.md: nothing else may use the axis'
  COB-IDs), so no controller could promise anything about them;
- reject (below the limit): sensor frames with a wrong length, a value outside its DBC
  range, a counter never sent recently, one every 0.4 s of loop time (`reject_limit` 5
  per `reject_window` 1 s of periods; in real time the wall clock's, in lock-step as
  fast as the loop runs) -> each counted, 0 faults; then `2 x reject_limit` in
  a burst -> the loop faults (the limit);
- fault at once: EMCY from the valve and from the sensor, heartbeat NMT stopped, a
  bus-off error frame -> a fault each, and reset works after the node's "fixed" frame.

Attribution (the 1 kHz loop on a loaded machine makes faults of its own, frames that
came late). The fuzz frames are sent in chunks (500 frames, or one slow reject); the
fault state and the driver's counters are read after each. A fault latched in a chunk
of a must-not class counts as TIMING-MADE, apart from the target, only when both hold:
(a) its detection is one of TIMING (`stale`: sensor frames missing or late; `velocity` /
`overruns`: a late period), or the valve's own setpoint timeout (setpoints late: its
EMCY 0x8250 seen on the bus by the observer), and (b) the driver took none of that
chunk's frames for a sensor frame: no reject or repeated-frame count beyond what the
chunk's frames are documented to make (0 in the ignore class; one by its reason per
slow reject) and what the emulator's own frames explain (its answers more than
late_window SYNCs late, seen by the observer node on the bus: rejected by counter), so
no fuzz frame can have made a period stale. Every other fault is FRAME-CAUSED (the target
is 0). A fault already latched before a class's first frame is not the class's: the
axis is re-armed first (Trial.arm, counted in load_faults_before). A must-fault frame
is sent once and counts as detected only by its own detection (e.g. `rig_read
(emcy_valve)`); a timing fault that latched first is that class' result, named.

`--lockstep` (faults_can.LOCKSTEP, what the tests run): the loop and the emulator's
plant in lock-step with limits sized for a slow harness, so the machine's timing makes
no fault: every must-fault frame faults with its own detection at the first send, and
a fault in a must-not class is the frames'.
"""

from __future__ import annotations

import json
import random
import sys
import time
from pathlib import Path
from typing import Any

# driver counters of frames it took for a sensor frame and refused
TAKEN = ("rejected_length", "rejected_range", "rejected_counter", "rejected_repeated")
# COB-ID function ranges of the axis (CiA 301 layout, deploy/README.md)
RANGES = (0x080, 0x180, 0x200, 0x280, 0x380, 0x700)
# [s] of loop time between the slow rejects: at most 3 within reject_window (1 s)
SLOW_REJECT_S = 0.4
EMCY_SETPOINT_TIMEOUT = 0x8250  # the valve's own fail-safe: no setpoint within rx_timeout_s


def run_can_fuzz(frames: int, seed: int, sched_fifo: int, work: Path,
                 arm_s: float = 1.0, rate_hz: float = 1000.0,
                 lockstep: bool = False) -> dict[str, Any]:
    from ehss_rt.bench.faults_can import run_child

    spec = {"frames": frames, "seed": seed, "sched_fifo": sched_fifo, "work": str(work),
            "arm_s": arm_s, "rate_hz": rate_hz, "lockstep": lockstep}
    out: dict[str, Any] = run_child("ehss_rt.bench.fuzz_can", spec, "fuzz (CAN frames)",
                                    300 + frames / 200)
    return out


def _ignored(rng: random.Random, codec: Any, ours: set[int]) -> tuple[str, Any]:
    import can

    k = rng.randrange(7)
    data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
    if k == 0:  # anywhere in the 11-bit space, not ours
        aid = rng.choice([i for i in rng.sample(range(0x800), 8) if i not in ours] or [0x7FF])
        return "unknown_id", can.Message(arbitration_id=aid, data=data, is_extended_id=False)
    if k == 1:  # in our function ranges, another node id
        aid = rng.choice(RANGES) + rng.randrange(4, 0x80)
        return "unknown_node", can.Message(arbitration_id=aid, data=data, is_extended_id=False)
    if k == 2:  # our IDs with the wrong length for their node: counted, never used
        aid = rng.choice([codec.position_id, codec.pressure_id])
        return "unknown_id", can.Message(arbitration_id=aid + 0x400, data=data,
                                         is_extended_id=False)  # 0x583/0x683: SDO range
    if k == 3:
        aid = rng.choice(sorted(ours))
        return "extended", can.Message(arbitration_id=aid, data=data, is_extended_id=True)
    if k == 4:
        aid = rng.choice(sorted(ours))
        return "remote", can.Message(arbitration_id=aid, is_remote_frame=True,
                                     dlc=rng.randrange(9), is_extended_id=False)
    if k == 5:
        return "heartbeat_ok", codec.heartbeat(rng.choice(["valve", "sensor"]),
                                               rng.choice([5, 127]))
    return "emcy_reset", codec.emcy(rng.choice(["valve", "sensor"]), 0x0000)


def _rejected(rng: random.Random, codec: Any, last_sync: int) -> tuple[str, Any]:
    import can
    from ehss_drivers import frames as F

    k = rng.randrange(3)
    # a counter not sent recently, from the SYNC last seen on the bus (in lock-step the
    # loop may have moved on by any amount before the driver reads the frame)
    stale = (last_sync - rng.randrange(60, 190)) % 256
    if k == 0:
        aid = rng.choice([codec.position_id, codec.pressure_id])
        n = rng.choice([0, 1, 2, 3, 4, 5, 7, 8])
        return "wrong_length", can.Message(arbitration_id=aid, is_extended_id=False,
                                           data=bytes(rng.randrange(256) for _ in range(n)))
    if k == 1:
        m = codec.message(F.POSITION)
        data = m.encode({"Position": rng.choice([-1, 1]) * rng.uniform(1001.0, 2000.0),
                         "PositionCounter": stale, "PositionStatus": 0}, strict=False)
        return "out_of_range", can.Message(arbitration_id=codec.position_id, data=data,
                                           is_extended_id=False)
    return "stale_counter", codec.position(rng.uniform(-0.05, 0.05), stale)


def late_beyond(log: list, t0: float, t1: float, late_window: int) -> int:
    """Sensor frames the emulator sent in [t0, t1) more than late_window SYNCs after the
    SYNC they answer (the driver rejects them by counter: timing, not the fuzz)."""
    from ehss_drivers import frames as F

    n, sync = 0, None
    for t, kind, _role, v in log:
        if kind == F.SYNC:
            sync = int(v["SyncCounter"])
        elif t0 <= t < t1 and sync is not None and kind in (F.POSITION, F.PRESSURE):
            c = F.counter_of(F.Decoded(kind, _role, v))
            if c is not None and (sync - c) % F.COUNTER_MODULO > late_window:
                n += 1
    return n


def child(spec: dict[str, Any]) -> int:
    import can
    from ehss_drivers import frames as F

    from ehss_rt.bench.faults_can import (
        CAN_ERR_BUSOFF,
        CAN_ERR_RESTARTED,
        TIMING,
        Trial,
        detection,
        write_config,
    )

    work = Path(spec["work"])
    cfg_path, cfg, _ = write_config(spec, "fuzz-can")
    rng = random.Random(spec["seed"])
    from ehss_drivers.options import parse_options

    opts = parse_options(cfg.rig.options)
    limit = opts.reject_limit
    Trial.arm_s = float(spec.get("arm_s", 1.0))
    tr = Trial(cfg_path, cfg, [], work)
    out: dict[str, Any] = {"frames": spec["frames"], "classes": {}}
    try:
        tr.connect()
        codec = tr.obs.codec
        ours = set(codec._by_id)
        if not tr.arm():
            raise RuntimeError(f"the axis does not track: {tr.pre_faults}")

        def rig() -> dict[str, Any]:
            h = tr.client.health()
            return {"faults": h.get("faults", 0), **h.get("rig", {})}

        def last_sync() -> int:
            for _t, kind, _r, v in reversed(tr.obs.log[-20:]):
                if kind == F.SYNC:
                    return int(v["SyncCounter"])
            return 0

        keys = ("unknown_ids", "own_echo", *TAKEN, "error_frames", "bus_off",
                "heartbeats_rx", "emcy_rx", "late", "stale_periods", "frames_missing")

        def diff(r0: dict, r1: dict) -> dict[str, int]:
            return {k: r1.get(k, 0) - r0.get(k, 0) for k in keys
                    if r1.get(k, 0) != r0.get(k, 0)}

        def valve_timed_out(t0: float) -> bool:
            """The valve's own setpoint timeout (EMCY 0x8250) on the bus since t0."""
            return any(t >= t0 and kind == F.EMCY and role == "valve"
                       and int(v["ErrorCode"]) == EMCY_SETPOINT_TIMEOUT
                       for t, kind, role, v in list(tr.obs.log))

        def fault_now() -> tuple[str, str] | None:
            f = tr.client.status()["fault"]
            if f is None:
                return None
            return detection(str(f["code"]), str(f["message"])), str(f["message"])

        def attribute(name: str, fault: tuple[str, str], counts: dict[str, int],
                      allowed: dict[str, int], t0: float) -> None:
            """The attribution rule (module doc): timing-made or frame-caused."""
            label, message = fault
            timing = label in TIMING or (label == "rig_read (emcy_valve)"
                                         and valve_timed_out(t0))
            allowed = dict(allowed)
            allowed["rejected_counter"] = allowed.get("rejected_counter", 0) + late_beyond(
                list(tr.obs.log), t0, time.monotonic(), opts.late_window)
            taken = {k: counts.get(k, 0) for k in TAKEN if counts.get(k, 0) > allowed.get(k, 0)}
            entry = {"class": name, "fault": f"{label}: {message}", "driver_counts": counts}
            if timing and not taken:
                timing_made.append(entry)
            else:
                frame_caused.append({**entry, "taken_beyond_documented": taken})
            tr.wait_clear(2.0)
            tr.arm()

        def cls(name: str, sent: dict[str, int], r0: dict, r1: dict, expect: str,
                faulted: str | None) -> None:
            out["classes"][name] = {"sent": sent, "expected": expect,
                                    "faults": r1["faults"] - r0["faults"], "fault": faulted,
                                    "driver_counts": diff(r0, r1)}

        timing_made: list[dict[str, Any]] = []
        frame_caused: list[dict[str, Any]] = []

        # 1. ignore: N frames while tracking, ~2 per period, in chunks of 500 (then the
        # fault state and the counters are read, a fault attributed and the axis re-armed)
        r0 = rig()
        sent: dict[str, int] = {}
        faults_ignore = 0
        rc, tc = r0, time.monotonic()
        t_next = tc
        for i in range(spec["frames"]):
            kind, msg = _ignored(rng, codec, ours)
            sent[kind] = sent.get(kind, 0) + 1
            tr.obs.bus.send(msg)
            t_next += 0.0005
            time.sleep(max(0.0, t_next - time.monotonic()))
            if i % 500 == 499 or i == spec["frames"] - 1:
                r1c = rig()
                f = fault_now()
                if f is not None:
                    faults_ignore += 1
                    attribute("ignore", f, diff(rc, r1c), {}, tc)
                    t_next = time.monotonic()
                rc, tc = rig(), time.monotonic()
        time.sleep(0.2)
        r1 = rig()
        cls("ignore", sent, r0, r1, "0 faults (ignored and counted)", None)
        out["classes"]["ignore"]["faults"] = faults_ignore
        out["tracking_after_ignore"] = tr.client.status()["state"] == "active"

        # 2. reject, below the limit: one every 0.4 s of loop time, each its own chunk
        r0 = rig()
        sent = {}
        faults_slow = 0
        reason = {"wrong_length": "rejected_length", "out_of_range": "rejected_range",
                  "stale_counter": "rejected_counter"}
        for _ in range(4 * limit):
            rc, tc = rig(), time.monotonic()
            kind, msg = _rejected(rng, codec, last_sync())
            sent[kind] = sent.get(kind, 0) + 1
            tr.obs.bus.send(msg)
            tr.wait_loop_s(SLOW_REJECT_S)
            f = fault_now()
            if f is not None:
                faults_slow += 1
                attribute("reject_below_limit", f, diff(rc, rig()), {reason[kind]: 1}, tc)
        cls("reject_below_limit", sent, r0, rig(),
            f"0 faults ({limit} rejects within reject_window fault)", None)
        out["classes"]["reject_below_limit"]["faults"] = faults_slow

        # 3. the same, 2 x reject_limit in a burst: the limit must fault; 4. fault at
        # once, each then "fixed" by its node and reset. Each must latch ITS detection.
        tr.wait_clear(3.0)  # the slow class' rejects out of reject_window

        def burst() -> None:
            for _ in range(2 * limit):
                tr.obs.bus.send(_rejected(rng, codec, last_sync())[1])

        fatal: dict[str, tuple[Any, Any, str]] = {
            "reject_burst": (burst, None, "rig_read (rejects)"),
            "emcy_valve": (codec.emcy("valve", 0xFF00, 0x81), codec.emcy("valve", 0),
                           "rig_read (emcy_valve)"),
            "emcy_sensor": (codec.emcy("sensor", 0x5000, 0x81), codec.emcy("sensor", 0),
                            "rig_read (emcy_sensor)"),
            "nmt_stopped_valve": (codec.heartbeat("valve", F.NMT_STOPPED),
                                  codec.heartbeat("valve", F.NMT_OPERATIONAL),
                                  "rig_read (nmt_valve)"),
            "bus_off": (can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                    data=bytes(8), is_extended_id=False),
                        can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True,
                                    data=bytes(8), is_extended_id=False),
                        "rig_read (bus_off)"),
        }
        resets = 0
        for name, (bad, fix, want) in fatal.items():
            got: str | None = None
            timing_first: list[str] = []
            r0 = rig()
            before = fault_now()
            if before is not None:  # a fault meanwhile: not this frame's (named)
                tr.wait_clear(2.0)
                tr.arm()
            t_sent = time.monotonic()
            if callable(bad):
                bad()
            else:
                tr.obs.bus.send(bad)
            code = tr.fault_code(2.0)
            got = None if code is None else detection(code, tr.message)
            # the valve's own setpoint timeout is an emcy_valve too: timing, not the frame
            late = got == "rig_read (emcy_valve)" and valve_timed_out(t_sent)
            if code is not None and (late or got in TIMING):
                timing_first = [f"{got}: {tr.message}"]
            cls(name, {name: 1}, r0, rig(), f"a fault at once: {want}",
                None if got is None else f"{got}: {tr.message}")
            out["classes"][name]["detected_as_expected"] = got == want and not late
            if timing_first:
                out["classes"][name]["timing_faults_first"] = timing_first
            if before is not None:
                out["classes"][name]["fault_before_sending"] = f"{before[0]}: {before[1]}"
            if fix is not None:
                tr.obs.bus.send(fix)
            tr.wait_clear(3.0)
            ok = tr.arm()
            if name == "reject_burst":
                out["reset_after_burst"] = ok
            else:
                resets += ok
        out["resets_after_fatal"] = f"{resets}/{len(fatal) - 1}"
    finally:
        out["process_exits"] = tr.close()  # a crash of either process, named
    c = out["classes"]
    must = [k for k in c if k not in ("ignore", "reject_below_limit")]
    out["targets"] = {
        "faults_in_must_not_classes": len(timing_made) + len(frame_caused),
        "faults_from_frames_that_must_not_fault": len(frame_caused),
        "frame_caused": frame_caused, "timing_made": timing_made,
        "frames_that_must_fault_did": (
            f"{sum(bool(c[k].get('detected_as_expected')) for k in must)}/{len(must)}"),
    }
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(child(json.loads(sys.argv[1])))
