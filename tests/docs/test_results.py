"""The results pages are made from the stored benchmark output, and each states where its
figures come from: the command, the date, the commit and the machine."""

from __future__ import annotations

import json

import pytest
import results  # tools/docgen, see conftest.py

REQUIRED = ("name", "command", "date", "commit", "machine", "result")


@pytest.mark.parametrize("name", list(results.PAGES))
def test_every_results_page_has_its_stored_run(name):
    env = results.load(name)
    assert env is not None, f"docs/results/data/{name}.json is missing: run the benchmark " \
        "through tools/docgen/run_bench.py"
    missing = [k for k in REQUIRED if k not in env]
    assert not missing, f"{name}.json lacks {missing}"
    for k in ("cpu", "cores", "kernel", "python", "load_average"):
        assert k in env["machine"], f"{name}.json: machine.{k}"


@pytest.mark.parametrize("name", list(results.PAGES))
def test_every_results_page_states_command_date_commit_and_machine(name):
    env = results.load(name)
    text = results.page(name)
    assert results._command(env) in text
    assert env["date"] in text
    assert env["commit"] in text
    assert env["machine"]["cpu"] in text


def test_the_comparison_page_has_every_run_beside_the_paper_and_the_deviations():
    env = results.load("compare")
    text = results.page("compare")
    assert "## Beside the paper's Tables 1-2" in text
    assert "0.5252 / 0.1594 / 0.1124" in text  # the paper's PID on the multi-sine, Table 1
    for r in env["result"]["rows"]:
        assert f"{r['Me_mm']:.3f} / {r['mu_mm']:.3f} / {r['sigma_mm']:.3f}" in text, r
    assert "(../paper-notes.md)" in text


def test_a_page_without_a_stored_run_says_so(monkeypatch, tmp_path):
    monkeypatch.setattr(results, "DATA", tmp_path)
    assert "No generated run is stored" in results.page("loop")


def test_figures_lay_out_percentiles_nested_keys_and_lists_of_rows():
    text = results.figures({"lateness_us": {"p50": 0.5, "p99": 12.0, "max": 30.0},
                            "rig": {"reads": 1000}, "rows": [{"kind": "a", "n": 1}]})
    assert "| `lateness_us` | p50 / p99 / max: 0.5 / 12 / 30 |" in text
    assert "| `rig.reads` | 1,000 |" in text
    assert "| kind | n |" in text and "| a | 1 |" in text


def test_run_bench_stores_the_command_and_its_json(tmp_path, monkeypatch):
    import run_bench

    monkeypatch.setattr(run_bench, "DATA", tmp_path)
    rc = run_bench.main(["--note", "n", "probe", "--", "python3", "-c",
                         "import json; print(json.dumps({'x': 1}))"])
    assert rc == 0
    env = json.loads((tmp_path / "probe.json").read_text())
    assert env["result"] == {"x": 1}
    assert env["command"].startswith("python3 -c")
    assert env["note"] == "n" and env["machine"]["cores"] >= 1


def test_run_bench_refuses_a_failed_command(tmp_path, monkeypatch):
    import run_bench

    monkeypatch.setattr(run_bench, "DATA", tmp_path)
    assert run_bench.main(["probe", "--", "python3", "-c", "raise SystemExit(3)"]) == 1
    assert not (tmp_path / "probe.json").exists()


def test_every_stored_run_file_belongs_to_a_page_and_is_shown_on_it():
    files = sorted(results.DATA.glob("*.json"))
    assert files
    for p in files:
        name = p.stem.split("--", 1)[0]
        assert name in results.PAGES, f"{p.name} feeds no results page"
        env = json.loads(p.read_text())
        assert not [k for k in REQUIRED if k not in env], p.name
        text = results.page(name)
        assert results._command(env) in text and env["date"] in text, p.name
