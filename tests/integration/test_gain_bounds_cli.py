"""`ehss-rt gain-bounds` (a real process) reproduces the package's measured maxima: the
runs are seeded, so the committed data/gain_bounds.json is what the study measures."""

from __future__ import annotations

import subprocess

import pytest

from ehss_rt.procs import EHSS_RT


@pytest.mark.slow
def test_the_package_holds_what_the_study_measures_for_pid() -> None:
    r = subprocess.run([*EHSS_RT, "gain-bounds", "--laws", "pid", "--check", "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "holds the measured bounds" in r.stdout


@pytest.mark.slow
def test_bad_arguments_are_refused_by_name() -> None:
    r = subprocess.run([*EHSS_RT, "gain-bounds", "--laws", "pid,lqr"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "lqr" in r.stderr and "known" in r.stderr
