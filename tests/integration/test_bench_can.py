"""`ehss-rt bench can` as a real process for a second (CI never runs the 20 s benchmark):
both phases ran (the raw echo before and after the service, the service against the
emulator), the JSON carries the documented figures, and the placement is what it says.
The figures themselves are measured, not asserted: they are this machine's timing."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
from netns_helpers import require_netns

from ehss_rt.bench.can import RTT_RATIO_LIMIT, placement
from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def test_placement_splits_the_loop_from_the_devices() -> None:
    host, dev = placement("split")
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        assert (host, dev) == ([], [])  # one CPU: nothing to split
    else:
        assert host == cpus[-1:] and dev == cpus[:-1] and not set(host) & set(dev)
    assert placement("shared") == ([], [])


def test_bench_can_runs_both_phases_and_reports_the_floor_twice() -> None:
    require_netns("bench can's CAN bus")
    r = subprocess.run([*EHSS_RT, "bench", "can", "--seconds", "1", "--echo-seconds", "0.5",
                        "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    assert "error" not in out, out
    # the echo ran twice, each end answered: the floor before and after the service
    before, after = out["raw_echo_p50_before_after_us"]
    assert before > 0 and after > 0
    assert out["raw_echo_rtt_us"]["p50"] == min(before, after)  # the stricter verdict
    assert out["echo"]["echoed"] >= out["echo"]["sent"] - out["echo"]["lost"] > 0
    # the service ran its loop against the emulator and measured the cycle
    assert out["periods"] >= 900 and out["period_rtt_us"]["p50"] > 0
    assert out["emulator"]["syncs"] > 0 and out["frames_sent"] > out["periods"]
    t = out["targets"]
    assert t["rtt_ratio_limit"] == RTT_RATIO_LIMIT["dbc"] == 1.5
    assert t["period_rtt_p50_over_raw_echo_p50"] == round(
        out["period_rtt_us"]["p50"] / out["raw_echo_rtt_us"]["p50"], 2)
    pl = out["placement"]
    assert pl["kind"] == "split"
    if len(os.sched_getaffinity(0)) >= 2:
        host, dev = placement("split")
        assert pl["loop_and_echo_client_cpus"] == host
        assert pl["emulator_and_echo_server_cpus"] == dev
        assert pl["loop_affinity"] == {"asked": host, "granted": host}  # the loop's own
