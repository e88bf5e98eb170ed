"""The executor path on a real Dask cluster: a `dask.distributed.LocalCluster`
(scheduler and 2 worker processes over TCP on loopback) runs `robustness` and `tune`
and gets exactly what the local run gets for the same seed; the CLI's `--dask ADDRESS`
reaches the same scheduler from another process.

Needs the ``dask`` extra (make venv installs it); under CI=true a missing dask is a
failure, not a skip.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from ehss_sim.executor import dask_executor
from ehss_sim.robustness import draw_samples, load_box, run_study
from ehss_sim.tuning import tune_controller


def _require_dask() -> None:
    try:
        import distributed  # noqa: F401
    except ImportError:
        if os.environ.get("CI") == "true":
            pytest.fail("dask.distributed is missing under CI=true: install the 'dask' extra")
        pytest.skip("dask.distributed not installed (pip install -e '.[dask]')")


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    _require_dask()
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      protocol="tcp", dashboard_address=None) as cluster:  # fmt: skip
        yield cluster.scheduler_address


def _rows(study: Any) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "cpu_s"} for r in study.rows]


@pytest.mark.slow
def test_robustness_on_dask_equals_local(scheduler: str) -> None:
    assert scheduler.startswith("tcp://127.0.0.1:")
    kw: dict[str, Any] = dict(samples=2, seed=3, references=["exp-sine", "sim-square"],
                              controllers=["pid", "proposed"], duration=1.0)  # fmt: skip
    local = run_study(**kw)
    ex = dask_executor(scheduler)
    try:
        remote = run_study(executor=ex, **kw)
        workers = ex._client.scheduler_info()["workers"]  # type: ignore[attr-defined]
    finally:
        ex.shutdown()
    assert len(workers) == 2
    assert _rows(remote) == _rows(local)
    assert len(local.rows) == 8


@pytest.mark.slow
def test_robust_tune_on_dask_equals_local(scheduler: str) -> None:
    plants = tuple(s.overlay for s in draw_samples(load_box(), 2, 1))
    kw: dict[str, Any] = dict(n_init=3, rounds=1, batch=2, duration_scale=0.1, seed=5,
                              plants=plants)  # fmt: skip
    local = tune_controller("dsc", None, **kw)
    ex = dask_executor(scheduler)
    try:
        remote = tune_controller("dsc", ex, **kw)
    finally:
        ex.shutdown()
    assert remote["gains"] == local["gains"]
    assert remote["objective_mm"] == local["objective_mm"]


@pytest.mark.slow
def test_cli_dask_address(scheduler: str) -> None:
    args = ["robustness", "--samples", "1", "--references", "exp-sine", "--controllers",
            "pid", "--duration", "0.5", "--json", "--no-progress"]  # fmt: skip
    exe = [str(Path(sys.executable).parent / "ehss-rt")]  # the installed console script
    remote = subprocess.run([*exe, *args, "--dask", scheduler], capture_output=True,
                            text=True, timeout=240, check=True)  # fmt: skip
    local = subprocess.run([*exe, *args], capture_output=True, text=True, timeout=240,
                           check=True)  # fmt: skip
    a, b = json.loads(remote.stdout), json.loads(local.stdout)
    assert a["summary"] == b["summary"] and a["samples"] == 1
