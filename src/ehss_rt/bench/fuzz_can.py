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
  range, a counter never sent recently, one every 0.4 s (`reject_limit` 5 per
  `reject_window` 1000 periods) -> each counted, 0 faults; then `2 x reject_limit` in
  a burst -> the loop faults (the limit);
- fault at once: EMCY from the valve and from the sensor, heartbeat NMT stopped, a
  bus-off error frame -> a fault each, and reset works after the node's "fixed" frame.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

TIMING = ("stale:", "velocity:", "overruns:",
          "rig_read: rig.read raised RigError: emcy_valve: valve node emergency 0x8250")
# COB-ID function ranges of the axis (CiA 301 layout, deploy/README.md)
RANGES = (0x080, 0x180, 0x200, 0x280, 0x380, 0x700)


def run_can_fuzz(frames: int, seed: int, sched_fifo: int, work: Path) -> dict[str, Any]:
    from ehss_drivers.netns import PrivateNetns, netns_unavailable_reason

    why = netns_unavailable_reason()
    if why is not None:
        raise SystemExit(f"ehss-rt bench fuzz: --can-frames needs a private network "
                         f"namespace: {why}")
    spec = {"frames": frames, "seed": seed, "sched_fifo": sched_fifo, "work": str(work)}
    with PrivateNetns("ehss-fuzz") as ns:
        p = subprocess.run(ns.cmd([sys.executable, "-m", "ehss_rt.bench.fuzz_can",
                                   json.dumps(spec)]),
                           capture_output=True, text=True, timeout=300 + frames / 200)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"CAN fuzz failed (exit {p.returncode}): {p.stderr[-2000:]}")
    out: dict[str, Any] = json.loads(lines[-1])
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
    stale = (last_sync - rng.randrange(60, 190)) % 256  # never sent recently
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


def child(spec: dict[str, Any]) -> int:
    import can
    from ehss_drivers import frames as F

    from ehss_rt.bench.faults_can import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, Trial, write_config

    work = Path(spec["work"])
    cfg_path, cfg, _ = write_config(spec, "fuzz-can")
    rng = random.Random(spec["seed"])
    from ehss_drivers.options import parse_options

    limit = parse_options(cfg.rig.options).reject_limit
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

        def cls(name: str, sent: dict[str, int], r0: dict, r1: dict, expect: str,
                faulted: str | None) -> None:
            keys = ("unknown_ids", "own_echo", "rejected_length", "rejected_range",
                    "rejected_counter", "error_frames", "bus_off", "heartbeats_rx",
                    "emcy_rx", "late")
            out["classes"][name] = {
                "sent": sent, "expected": expect, "faults": r1["faults"] - r0["faults"],
                "fault": faulted,
                "driver_counts": {k: r1.get(k, 0) - r0.get(k, 0) for k in keys
                                  if r1.get(k, 0) != r0.get(k, 0)}}

        # 1. ignore: N frames while tracking, ~2 per period; every 500 frames the fault
        # state is read, a latched fault recorded and the axis re-armed (then go on)
        r0 = rig()
        sent: dict[str, int] = {}
        seen: list[str] = []
        t_next = time.monotonic()
        for i in range(spec["frames"]):
            kind, msg = _ignored(rng, codec, ours)
            sent[kind] = sent.get(kind, 0) + 1
            tr.obs.bus.send(msg)
            t_next += 0.0005
            time.sleep(max(0.0, t_next - time.monotonic()))
            if i % 500 == 499 or i == spec["frames"] - 1:
                f = tr.client.status()["fault"]
                if f is not None:
                    seen.append(f"{f['code']}: {f['message']}")
                    tr.wait_clear(2.0)
                    tr.arm()
                    t_next = time.monotonic()
        time.sleep(0.2)
        cls("ignore", sent, r0, rig(), "0 faults (ignored and counted)",
            "; ".join(seen) or None)
        out["tracking_after_ignore"] = tr.client.status()["state"] == "active"

        # 2. reject, below the limit: one every 0.4 s
        r0 = rig()
        sent = {}
        n_slow = 4 * limit
        for _ in range(n_slow):
            kind, msg = _rejected(rng, codec, last_sync())
            sent[kind] = sent.get(kind, 0) + 1
            tr.obs.bus.send(msg)
            time.sleep(0.4)
        f = tr.client.status()["fault"]
        cls("reject_below_limit", sent, r0, rig(),
            f"0 faults ({limit} rejects within reject_window fault)",
            None if f is None else f"{f['code']}: {f['message']}")
        # 3. the same, 2 x reject_limit in a burst: the limit must fault
        if f is not None:  # a timing fault of the loaded machine meanwhile: re-arm first
            tr.wait_clear(3.0)
            tr.arm()
        tr.wait_clear(3.0)  # the slow class' rejects out of reject_window
        r0 = rig()
        sent = {}
        for _ in range(2 * limit):
            kind, msg = _rejected(rng, codec, last_sync())
            sent[kind] = sent.get(kind, 0) + 1
            tr.obs.bus.send(msg)
        code = tr.fault_code(2.0)
        cls("reject_burst", sent, r0, rig(), "a fault (reject_limit reached)",
            None if code is None else f"{code}: {tr.message}")
        tr.wait_clear(3.0)
        out["reset_after_burst"] = tr.arm()

        # 4. fault at once, each then "fixed" by its node and reset
        fatal = {
            "emcy_valve": (codec.emcy("valve", 0xFF00, 0x81), codec.emcy("valve", 0)),
            "emcy_sensor": (codec.emcy("sensor", 0x5000, 0x81), codec.emcy("sensor", 0)),
            "nmt_stopped_valve": (codec.heartbeat("valve", F.NMT_STOPPED),
                                  codec.heartbeat("valve", F.NMT_OPERATIONAL)),
            "bus_off": (can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                    data=bytes(8), is_extended_id=False),
                        can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True,
                                    data=bytes(8), is_extended_id=False)),
        }
        resets = 0
        for name, (bad, fix) in fatal.items():
            r0 = rig()
            tr.obs.bus.send(bad)
            code = tr.fault_code(2.0)
            cls(name, {name: 1}, r0, rig(), "a fault at once",
                None if code is None else f"{code}: {tr.message}")
            tr.obs.bus.send(fix)
            tr.wait_clear(3.0)
            resets += tr.arm()
        out["resets_after_fatal"] = f"{resets}/{len(fatal)}"
    finally:
        out["process_exits"] = tr.close()  # a crash of either process, named
    c = out["classes"]
    must_not = ("ignore", "reject_below_limit")
    must = [k for k in c if k not in must_not]
    # a fault of a must-not class by its cause: timing (the loaded machine: stale
    # sensor frames, a velocity spike of the real-time plant, the valve's setpoint
    # timeout) or a frame the driver should have ignored/only counted (the target)
    frame_caused = [m for k in must_not if k in c and c[k]["fault"]
                    for m in c[k]["fault"].split("; ") if not m.startswith(TIMING)]
    out["targets"] = {
        "faults_in_must_not_classes": sum(c[k]["faults"] for k in must_not if k in c),
        "faults_from_frames_that_must_not_fault": len(frame_caused),
        "frame_caused": frame_caused,
        "frames_that_must_fault_did": f"{sum(bool(c[k]['fault']) for k in must)}/{len(must)}",
    }
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(child(json.loads(sys.argv[1])))
