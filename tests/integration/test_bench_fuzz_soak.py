"""`ehss-rt bench fuzz` with a small N and `ehss-rt bench soak --minutes 0.2` as real
processes (CI never runs the 100,000-message fuzz or the 10-minute soak): the JSON
carries the documented figures, every fuzzed request was answered as the protocol
says, the rig never changed, and the soak recorded every sample it was sent."""

from __future__ import annotations

import json
import subprocess

import pytest
from netns_helpers import require_netns

from ehss_rt.procs import EHSS_RT

pytestmark = pytest.mark.slow
# the fuzz must outlast its first 0.5 s window (bench/fuzz.py PAIR_S) for a pair: 400
# messages took 1.3 s here with the child's start (spawn) but could end inside the window
# on a fast machine; 2000 take a 0.3 ms round trip each at the least (> 0.6 s)
MESSAGES = 2000
# the test asserts none of the RSS or idle-window figures: a 2048-sample ring wraps (the
# RSS baseline's wait) within the start, and 1 s idle windows still give each its p99;
# the code run is the benchmark's, only sized (the defaults: 16384, 4 s)
RING, IDLE_S = 2048, 1.0


def test_fuzz_small_n_answers_everything_and_changes_nothing() -> None:
    r = subprocess.run([*EHSS_RT, "bench", "fuzz", "--messages", str(MESSAGES), "--warmup",
                        "50", "--ring", str(RING), "--idle-s", str(IDLE_S), "--json"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["ring"] == RING and out["idle_s"] == IDLE_S
    f = out["fuzz"]
    assert f["sent"] == MESSAGES and f["unanswered"] == 0 and f["bad_replies"] == []
    assert f["ok"] + f["error"] + f["dropped_oversize"] == MESSAGES
    assert out["answered_fraction"] == 1.0 and out["rig_changes"] == 0
    assert out["faults"] == 0
    assert set(out["lateness_p99_us"]) == {"idle", "fuzz", "ratio"}
    # the paired windows (fuzzer paused every second 0.5 s): the run is longer than the
    # first fuzz window, so it has a pair, and each pair its ratio (the value: measured)
    paired = out["lateness_p99_paired"]
    assert paired["pairs"] >= 1 and paired["ratio_median"] > 0, paired
    assert set(out["targets"]) == {"answered_100pct", "lateness_ratio_le_1_2",
                                   "lateness_paired_ratio_le_1_2", "faults_0",
                                   "rss_growth_lt_5mb", "rig_unchanged"}


@pytest.mark.netns
def test_soak_short_run_structure() -> None:
    require_netns("the soak's CAN bus")
    r = subprocess.run([*EHSS_RT, "bench", "soak", "--minutes", "0.2", "--json"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert out["per_minute"] and out["per_minute"][0]["samples"] > 1000
    assert out["telemetry_lost"] == 0 and out["samples_recorded"] > 1000
    # frames flowed: 12 s at 1 kHz is ~24,000 frames (SYNC + setpoint per period);
    # measured 25,060 at a load average of ~7, so 10,000 leaves the loaded machine 2.5x
    assert out["can_frames_tx"] > 10_000 and out["can_frames_lost"] is not None
    assert "cycles" in out["commander"]  # the commander ran (faults on a loaded machine may
    # cost it its cycles: measured, not asserted)
    assert set(out["targets"]) == {"telemetry_lost_0", "can_frames_lost_0", "faults_0",
                                   "faults_during_soak_0", "rss_growth_lt_5mb",
                                   "p99_drift_le_2x"}
    assert all(v in (0, -15) for v in out["exit"].values()), out["exit"]


@pytest.mark.parametrize(("args", "message"), [
    (["--ring", "1000"], "--ring must be a power of two >= 256"),
    (["--ring", "128"], "--ring must be a power of two >= 256"),
    (["--idle-s", "0"], "--idle-s must be > 0"),
])
def test_fuzz_refuses_a_bad_size(args: list[str], message: str) -> None:
    r = subprocess.run([*EHSS_RT, "bench", "fuzz", "--messages", "10", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and message in r.stderr, r.stderr[-2000:]
