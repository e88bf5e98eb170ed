"""`ehss-rt bench fuzz --messages 0 --can-frames 400 --lockstep --json` as a real
process: frames onto the private-netns udp_multicast bus into the CanRig driver of a
serving `ehss-rt serve` with the rig emulator in its own process. Frames the protocol
says are ignored or only counted fault nothing, each rejected frame is counted by its
reason, every frame that must fault latches its own detection at its one send, and reset
works after each.

`--lockstep` (bench/faults_can.py LOCKSTEP): the loop and the emulator's plant in
lock-step with limits sized for a slow harness, as the vcan suite runs, so a stall of
this shared machine makes no fault: every fault is the frames', and the test asserts 0
in the classes that must not fault (the real-time attribution of timing-made faults is
the benchmark's at 1 kHz, not asserted here)."""

from __future__ import annotations

import pytest
from netns_bench import run_bench

pytestmark = [pytest.mark.netns, pytest.mark.slow]
# in lock-step the rate sets the virtual period only; the bench's default 1 kHz keeps the
# claim's backup watchdog (loop time) behind the client's heartbeats (faults_can.LOCKSTEP)
ARGS = ["--lockstep"]


def test_can_fuzz_faults_only_where_the_protocol_says() -> None:
    out = run_bench(["fuzz", "--messages", "0", "--can-frames", "400", *ARGS], 300)["can"]
    c = out["classes"]
    assert sum(c["ignore"]["sent"].values()) == 400
    t = out["targets"]
    assert t["faults_in_must_not_classes"] == 0, (t["frame_caused"], t["timing_made"])
    assert t["frames_that_must_fault_did"] == "5/5", {
        k: (v["fault"], v.get("timing_faults_first"), v.get("fault_before_sending"))
        for k, v in c.items()}
    for k, v in c.items():
        assert "fault_before_sending" not in v, (k, v)
    sent = c["reject_below_limit"]["sent"]
    got = c["reject_below_limit"]["driver_counts"]
    assert got.get("rejected_length", 0) == sent.get("wrong_length", 0)
    assert got.get("rejected_range", 0) == sent.get("out_of_range", 0)
    # a stale counter is never used. Which count it lands in depends on how far the
    # lock-step loop, which runs unpaced, has moved on since the bench read the counter on
    # the bus: out of order (rejected_counter), within late_window (late), or, 1 in 256,
    # the current SYNC's (two answers to one SYNC: rejected_repeated)
    by_counter = sum(got.get(k, 0) for k in ("rejected_counter", "late", "rejected_repeated"))
    assert by_counter == sent.get("stale_counter", 0), got
    assert out["resets_after_fatal"] == "4/4" and out["reset_after_burst"]
    assert out["process_exits"] == {}
