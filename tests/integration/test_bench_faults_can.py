"""`ehss-rt bench faults --kinds can_valve_emcy,emulator_killed --repeat 1 --json` as a
real process: the service and the rig emulator in their own processes over python-can
udp_multicast inside a private network namespace the benchmark makes. A valve EMCY sent
onto the bus latches rig_read, SIGKILL of the emulator latches stale, each reaches the
null setpoint on the bus, and reset -> activate -> tracking works after the repair.

A killed emulator is a correct detection when the supervisor's `stale` latches (after
max_stale_periods = 3 tolerated: the one judge of freshness) or a lost node heartbeat
(a device condition of the driver) comes first. Nothing else is. The bench arms each
try once: a try that could not be armed fails this test (nothing is retried)."""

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


def test_can_fault_kinds_latch_reach_null_and_reset() -> None:
    out = run_bench(["faults", "--kinds", "can_valve_emcy,emulator_killed", "--repeat", "1",
                     *RATE], 240)
    rows = {row["kind"]: row for row in out["rows"]}
    assert set(rows) == {"can_valve_emcy", "emulator_killed"}
    assert rows["can_valve_emcy"]["detected_by"] == ["rig_read (emcy_valve)"]
    killed = rows["emulator_killed"]
    assert set(killed["accepted"]) == {"stale", "rig_read (heartbeat_lost_valve)",
                                       "rig_read (heartbeat_lost_sensor)"}
    assert set(killed["detected_by"]) <= set(killed["accepted"]), killed
    # counted from the end of the window of the detection that fired
    windows = {"stale": 3}  # max_stale_periods
    # else a lost heartbeat: heartbeat_timeout_s 0.5 s at 100 Hz
    assert killed["window_periods"] == windows.get(killed["detected_by"][0], 50), killed
    for row in rows.values():
        assert row["path"] == "can (netns udp_multicast)"
        assert row["tracking_before"] == 1, row["load_faults_before_injection"]
        assert row["tries"] == 1 and row["latched_every_time"], row
        assert row["safe_every_time"] and row["periods_to_safe_max"] is not None, row
        assert row["reset_ok"] == 1, row
        assert row["samples_lost"] == 0, row
