"""`ehss-rt bench faults --kinds can_valve_emcy,emulator_killed --repeat 1 --json` as a
real process: the service and the rig emulator in their own processes over python-can
udp_multicast inside a private network namespace the benchmark makes. A valve EMCY sent
onto the bus latches rig_read, SIGKILL of the emulator latches stale, each reaches the
null setpoint on the bus, and reset -> activate -> tracking works after the repair."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from ehss_drivers.netns import netns_unavailable_reason

EHSS_RT = [sys.executable, "-c", "import sys; from ehss_rt.cli import main; sys.exit(main())"]

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def test_can_fault_kinds_latch_reach_null_and_reset() -> None:
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(f"no private network namespace for udp_multicast: {reason}")
    r = subprocess.run([*EHSS_RT, "bench", "faults", "--kinds", "can_valve_emcy,emulator_killed",
                        "--repeat", "1", "--json"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = {row["kind"]: row for row in json.loads(r.stdout)["rows"]}
    assert set(rows) == {"can_valve_emcy", "emulator_killed"}
    assert rows["can_valve_emcy"]["detected_by"] == ["rig_read"]
    assert rows["emulator_killed"]["detected_by"] == ["stale"]
    assert rows["emulator_killed"]["window_periods"] == 3  # max_stale_periods
    for row in rows.values():
        assert row["path"] == "can (netns udp_multicast)"
        assert row["tries"] == 1 and row["latched_every_time"], row
        assert row["safe_every_time"] and row["periods_to_safe_max"] is not None, row
        assert row["reset_ok"] == 1, row
        assert row["samples_lost"] == 0, row
