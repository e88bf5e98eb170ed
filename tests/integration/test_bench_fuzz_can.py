"""`ehss-rt bench fuzz --messages 0 --can-frames 400 --json` as a real process: frames
onto the private-netns udp_multicast bus into the CanRig driver of a serving `ehss-rt
serve` with the rig emulator in its own process. Frames the protocol says are ignored
or only counted fault nothing, each rejected frame is counted by its reason, every frame
that must fault latches its own detection, and reset works after each.

Faults the loaded machine makes (sensor frames missing or late at 1 kHz) are counted
apart by the rule of bench/fuzz_can.py: only a timing detection (stale, rig_read
(stale), velocity, overruns, the valve's setpoint timeout) in a chunk whose frames the
driver took for no sensor frame beyond what is documented; 0 other faults is asserted."""

from __future__ import annotations

import pytest
from netns_bench import run_bench

pytestmark = [pytest.mark.netns, pytest.mark.slow]
# --arm-s 0.3: on this shared VM a lone SCHED_FIFO thread sleeping 1 ms sees a stall of
# more than 5 ms about once per 1.3 s (measured: README "The CAN path"), each a load-made
# `stale` at 1 kHz, so 1 s of fault-free tracking before each injection can take dozens
# of attempts. A shorter arming window changes nothing these tests assert (the fault
# injected into a tracking axis, its detection, the null, the reset); the README figures
# use the default 1 s.


def test_can_fuzz_faults_only_where_the_protocol_says() -> None:
    out = run_bench(["fuzz", "--messages", "0", "--can-frames", "400", "--arm-s", "0.3"],
                    300)["can"]
    c = out["classes"]
    assert sum(c["ignore"]["sent"].values()) == 400
    t = out["targets"]
    assert t["faults_from_frames_that_must_not_fault"] == 0, t["frame_caused"]
    assert t["faults_in_must_not_classes"] == len(t["timing_made"])
    for e in t["timing_made"]:  # each by the rule: a timing detection, no frame taken
        assert e["fault"].split(":")[0] in ("stale", "rig_read (stale)", "velocity",
                                            "overruns", "rig_read (emcy_valve)"), e
    assert t["frames_that_must_fault_did"] == "5/5", {
        k: (v["fault"], v.get("timing_faults_first")) for k, v in c.items()}
    sent = c["reject_below_limit"]["sent"]
    got = c["reject_below_limit"]["driver_counts"]
    assert got.get("rejected_length", 0) == sent.get("wrong_length", 0)
    assert got.get("rejected_range", 0) == sent.get("out_of_range", 0)
    assert got.get("rejected_counter", 0) >= sent.get("stale_counter", 0)
    assert out["resets_after_fatal"] == "4/4" and out["reset_after_burst"]
    assert out["process_exits"] == {}
