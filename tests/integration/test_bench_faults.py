"""`ehss-rt bench faults --kinds quick --repeat 1 --json` as a real process: the JSON
has one row per kind with the documented keys, each fault latched with its code,
reached the safe output, left a black-box file (latched faults), and reset ->
activate -> tracking worked afterwards. The full matrix is run for the README, not here."""

from __future__ import annotations

import json
import subprocess

import pytest

from ehss_rt.procs import EHSS_RT

KEYS = {"kind", "path", "detected_by", "expected", "window", "window_periods",
        "periods_to_safe_p50", "periods_to_safe_max", "from_observable_p50",
        "from_observable_max", "safe_every_time", "latched_every_time", "reset_ok", "tries",
        "samples_lost", "blackbox_files", "accepted"}

pytestmark = pytest.mark.slow
# each try armed, and each reset shown to work, by 0.5 s of fault-free tracking (the
# bench's default: 1 s): 500 periods on the trajectory, with the approach started and
# |e| < 2 mm at their end, what "tracking works" asserts here; the detections need no
# more (the frozen check, the one needing motion, latched at 0.5 s as at 1 s: measured)
ARM = ["--arm-s", "0.5"]


def test_quick_fault_matrix_structure_and_reset() -> None:
    r = subprocess.run([*EHSS_RT, "bench", "faults", "--kinds", "quick", "--repeat", "1",
                        *ARM, "--json"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    rows = {row["kind"]: row for row in out["rows"]}
    assert set(rows) == {"position_frozen", "position_nan", "controller_diverged",
                         "host_app_killed"}
    for row in rows.values():
        assert set(row) == KEYS
        assert row["tries"] == 1 and row["reset_ok"] == 1, row
        assert row["safe_every_time"], row
    assert rows["position_frozen"]["detected_by"] == ["frozen_sensor"]
    assert rows["position_nan"]["detected_by"] == ["nonfinite_measurement"]
    # set_gains with gamma_i = 1e4: the weights pass weight_max, the valve is null at once
    div = rows["controller_diverged"]
    assert div["detected_by"] == ["controller_diverged"] and div["periods_to_safe_max"] == 0
    assert div["window"] == "weights_growth" and div["window_periods"] > 0
    for k in ("position_frozen", "position_nan", "controller_diverged"):
        assert rows[k]["latched_every_time"] and rows[k]["blackbox_files"] == 1
    assert rows["host_app_killed"]["window"] == "heartbeat_timeout_s"
    # one start per try, after bounded waits for the loop keeping time and the axis at
    # rest (bench/faults.py); a wait in vain is reported, the start then refused or not
    assert set(out["waits"]) == {"keeping_time", "at_rest"}
    assert out["waits"]["at_rest"]["n"] >= len(rows) and out["waits"]["at_rest"]["in_vain"] == 0
    assert set(out["targets"]) == {"safe_within_3_after_window", "reset_every_time",
                                   "samples_lost", "config_refused"}


def test_bench_faults_validates_its_arguments() -> None:
    r = subprocess.run([*EHSS_RT, "bench", "faults", "--repeat", "0"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0 and "--repeat must be >= 1" in r.stderr
    r = subprocess.run([*EHSS_RT, "bench", "faults", "--kinds", "nope"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0 and "unknown kinds ['nope']" in r.stderr
