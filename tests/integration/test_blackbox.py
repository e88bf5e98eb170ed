"""The fault black box on a real lock-step Service on the simulated rig: a fault
injected through the rig latches, and the black-box thread writes the pre_s before and
the post_s after it (1 s and 0.5 s here; 10 s and 1 s by default) with the fault record
and the config; disk use is bounded (oldest removed first); `ehss-host blackbox
list|plot` read the files."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
from ehss_sim.sim_rig import SimRig

from ehss_rt.blackbox import BlackBox, list_files
from ehss_rt.config import config_from_dict
from ehss_rt.host.recorded_run import Recording
from ehss_rt.procs import EHSS_HOST as HOST
from ehss_rt.service import Service
from ehss_rt.telemetry import FAULT_INDEX


def _fault_and_reset(svc: Service, rig: SimRig, kind: str, value: float = 0.0) -> int:
    """Let 1.2 s run, inject `kind`, wait for the latch, clear it, reset; the period."""
    svc.wait_periods(1_200, timeout=60.0)
    n = svc.sup.faults
    rig.inject(kind, value)
    deadline = time.monotonic() + 10.0
    while svc.sup.faults == n and time.monotonic() < deadline:
        time.sleep(0.001)
    k = svc.sup.fault_period
    rig.clear_faults()
    svc.wait_periods(700, timeout=60.0)  # the post_s after the fault
    svc.call("reset")
    return k


def _three_faults(blackbox: dict, look_late: bool = False) -> tuple[list[int], BlackBox]:
    """A lock-step PID service with the black box: nan, p_range, x_range latched and reset
    in turn (the box starts looking only after all three if `look_late`); their periods
    and the box, once it has written three files (or 10 s)."""
    cfg = config_from_dict({"loop": {"mode": "lockstep"}, "controller": {"name": "pid"},
                            "blackbox": blackbox})
    rig = SimRig.from_config(cfg)
    svc = Service(cfg, rig)
    box = BlackBox(svc, cfg.blackbox)
    svc.start()
    if not look_late:
        box.start()
    try:
        ks = [_fault_and_reset(svc, rig, kind, v)
              for kind, v in (("nan", 0.0), ("p_range", 30e6), ("x_range", 0.5))]
        if look_late:
            box.start()
        deadline = time.monotonic() + 10.0
        while len(box.written) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        box.stop()
        svc.stop()
    return ks, box


@pytest.mark.slow
def test_each_latched_fault_leaves_a_bounded_file(tmp_path: Path) -> None:
    bb_dir = tmp_path / "bb"
    ks, box = _three_faults({"dir": str(bb_dir), "max_files": 2, "pre_s": 1.0, "post_s": 0.5})
    assert len(box.written) == 3 and box.removed == 1 and not box.errors
    files = list_files(bb_dir)
    assert [f["code"] for f in files] == ["out_of_range", "out_of_range"]  # oldest went
    rec = Recording.load(files[-1]["file"])
    bb = rec.meta["blackbox"]
    assert bb["period"] == ks[-1] and bb["fault"]["code"] == "out_of_range"
    assert "position x=" in bb["fault"]["message"]
    assert rec.meta["config"]["blackbox"]["max_files"] == 2
    seq = rec.cols["seq"]
    assert seq == list(range(ks[-1] - 1_000, ks[-1] + 501)) and rec.lost == 0
    i = seq.index(ks[-1])
    assert rec.cols["fault"][i] == FAULT_INDEX["out_of_range"] and rec.cols["fault"][i - 1] == 0
    r = subprocess.run([*HOST, "blackbox", "list", str(bb_dir), "--json"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert [x["file"] for x in json.loads(r.stdout)] == [f["file"] for f in files]
    png = tmp_path / "f.png"
    r = subprocess.run([*HOST, "blackbox", "plot", files[-1]["file"], "--out", str(png)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000


def test_faults_latched_between_two_looks_each_get_a_file(tmp_path: Path) -> None:
    """The writer may look late (a loaded machine, a lock-step loop 50x real time): every
    fault latched meanwhile still gets its own file, from the supervisor's fault log."""
    ks, box = _three_faults({"dir": str(tmp_path), "pre_s": 0.2, "post_s": 0.1}, look_late=True)
    assert len(box.written) == 3 and not box.errors
    files = list_files(tmp_path)
    assert sorted(f["period"] for f in files) == ks
    metas = [Recording.load(f["file"]).meta["blackbox"] for f in files]
    assert sorted(m["latched_count"] for m in metas) == [1, 2, 3]
    assert all(m["missed_before"] == 0 for m in metas)
