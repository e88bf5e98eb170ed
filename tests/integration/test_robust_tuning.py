"""The family-robust gain sets: what `tune --robust` searches with (the fixed options
run in every candidate), the baselines tuned the same way, and the commissioned-vs-
robust study (`ehss-rt commissioned-vs-robust`) on one plant."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

import pytest
from ehss_sim.robustness import draw_samples, load_box
from ehss_sim.tuning import RING_MM, SEARCH_BOX, TUNE_AS, Candidate, tune_controller

from ehss_rt.config import Config
from ehss_rt.controllers import load_tuned_gains, make_controller
from ehss_rt.telemetry import CONTROLLER_INDEX

EXE = str(Path(sys.executable).parent / "ehss-rt")


class InlineExecutor(Executor):
    """Runs each task at submit, in this process, and keeps what it was given."""

    def __init__(self) -> None:
        self.items: list[Any] = []

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        self.items.append(args[0])
        f: Future[Any] = Future()
        f.set_result(fn(*args, **kwargs))
        return f


@pytest.mark.parametrize("name", ["nn-robust", "proposed-robust"])
def test_every_candidate_runs_the_fixed_options(name: str) -> None:
    """e-modification and freeze-on-saturation are not searched but fixed: the runs that
    score a candidate must use them, or the search tunes another law than it stores."""
    plants = tuple(s.overlay for s in draw_samples(load_box(), 1, 1))
    ex = InlineExecutor()
    res = tune_controller(name, ex, n_init=1, rounds=1, batch=1, duration_scale=0.1,
                          plants=plants)  # fmt: skip
    assert len(ex.items) == 3
    for c in ex.items:
        assert isinstance(c, Candidate)
        assert c.gains["leakage"] == "e" and c.gains["freeze_on_saturation"] is True
        assert set(SEARCH_BOX[name]) <= set(c.gains)
    assert res["gains"]["leakage"] == "e" and res["gains"]["freeze_on_saturation"] is True


def test_baselines_are_tuned_like_proposed_robust() -> None:
    """pid/dsc/nn-robust: the ring-penalised objective (TUNE_AS), their own law's box,
    started from their -tuned sets."""
    assert TUNE_AS == {"proposed-robust": "proposed", "pid-robust": "pid",
                       "dsc-robust": "dsc", "nn-robust": "nn"}  # fmt: skip
    assert RING_MM > 0
    assert SEARCH_BOX["pid-robust"] == SEARCH_BOX["pid"]
    assert SEARCH_BOX["dsc-robust"] == SEARCH_BOX["dsc"]
    assert SEARCH_BOX["nn-robust"] == SEARCH_BOX["proposed-robust"]


@pytest.mark.parametrize("name", ["pid-robust", "dsc-robust", "nn-robust", "proposed-robust"])
def test_robust_sets_come_from_the_package(name: str) -> None:
    stored, _ = load_tuned_gains(name)
    assert stored is not None, f"tuned_gains.json has no {name!r}"
    c = make_controller(name, Config(), 1e-3)
    assert c.gains_source.startswith("tuned (tuned_gains.json")
    assert c.gains.model_dump() == {**c.gains.model_dump(), **stored}


def test_telemetry_index_of_proposed_robust_is_stable() -> None:
    """Recordings store the law's index: new names must not move an existing one."""
    assert CONTROLLER_INDEX["proposed-robust"] == 10
    assert len(set(CONTROLLER_INDEX.values())) == len(CONTROLLER_INDEX)


@pytest.mark.slow
def test_commissioned_vs_robust_one_plant(tmp_path: Path) -> None:
    """The CLI end to end on one plant, one reference and a tiny search: the chain
    identifies, tunes on the identified model and verifies both sets on the true plant."""
    out = tmp_path / "c"
    p = subprocess.run([EXE, "commissioned-vs-robust", "--plants", "1", "--references",
                        "exp-sine", "--budget", "2,1,2", "--json", "--out", str(out),
                        "--no-progress"], capture_output=True, text=True, timeout=280)  # fmt: skip
    assert p.returncode == 0, p.stderr
    rec = json.loads(p.stdout)
    assert rec == json.loads((out / "commissioned.json").read_text())
    lines = (out / "rows.jsonl").read_text().splitlines()  # each plant as it was done
    assert [json.loads(x) for x in lines] == rec["rows"]
    assert rec["seed"] == 3 and rec["law"] == "proposed-robust"
    (row,) = rec["rows"]
    assert "error" not in row, row.get("error")
    assert row["tune_evaluations"] == 1 + 2 + 2
    for way in ("commissioned", "family", "family-identified"):
        r = row["runs"]["exp-sine"][way]
        assert math.isfinite(r["Me_mm"]) and r["Me_mm"] < 5.0
    # the identified model is close to the truth on the groups the experiment resolves
    assert all(abs(row["ident_rel_error"][k]) < 0.2 for k in ("Kq", "m"))
    v = row["verdict"]["exp-sine"]
    assert v["winner"] in ("commissioned", "family")
    assert (v["why"] == "") == (v["winner"] == "commissioned")
    assert rec["summary"][0]["plants"] == 1


@pytest.mark.slow  # a real process each (docs/testing.md)
@pytest.mark.parametrize(("args", "msg"), [
    (["--plants", "0"], "--plants: must be >= 1"),
    (["--budget", "5,x"], "--budget: expected N_INIT,ROUNDS,BATCH"),
    (["--references", "nope"], "--references: unknown ['nope']"),
])
def test_commissioned_bad_arguments(args: list[str], msg: str) -> None:
    p = subprocess.run([EXE, "commissioned-vs-robust", *args], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert p.returncode != 0 and msg in p.stderr


@pytest.mark.slow  # a real process
def test_tune_refuses_a_whole_set_as_a_fragment(tmp_path: Path) -> None:
    """A -robust set is a whole gain set (tuned_gains.json's form), not the
    [controller.tuned.pid/dsc] fragment `tune` writes by default: refused before work."""
    p = subprocess.run([EXE, "tune", "--controllers", "nn-robust", "--robust", "2"],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)  # fmt: skip
    assert p.returncode != 0 and "give --out FILE.json" in p.stderr
    assert not (tmp_path / "tuned.toml").exists()
