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
# --rate-hz 100: on this shared VM a lone SCHED_FIFO thread sleeping 1 ms stalls more
# than 5 ms about once per 1.3 s, and the hypervisor steals up to half the CPU at times
# (measured: README "The CAN path"); at 1 kHz each such stall is a load-made `stale`,
# and in the full host suite the axis could not be armed at all. As the vcan suite does
# where the machine cannot keep 1 kHz (shared/notes), the CAN loop runs at a rate the
# platform keeps; what these tests assert (the detection of each fault, the null on the
# bus, the reset, the attribution of fuzz faults) does not depend on the rate. The
# README's figures are the benchmark's at 1 kHz.
RATE = ["--rate-hz", "100"]


def test_can_fuzz_faults_only_where_the_protocol_says(retries) -> None:
    out = run_bench(["fuzz", "--messages", "0", "--can-frames", "400", *RATE], 300)["can"]
    c = out["classes"]
    # the bench sends a must-fault frame again when a timing fault latched first (at
    # most 3 times): counted in the suite's retry summary, never hidden
    retries.count("bench fuzz: must-fault frame sent again after a timing fault",
                  sum(len(v.get("timing_faults_first", [])) for v in c.values()))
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
