"""`ehss-rt config check FILE` and the example configs it keeps complete: deploy/sim.toml
writes out every key (at its default), the rig templates set and mark every key a rig
builder must set, and the effective config printed is itself a config that loads to
the same thing."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ehss_rt.apps.config_check import REQUIRED, check, options_model
from ehss_rt.config import Config, load_config, read_toml
from ehss_rt.supervisor import SupervisorConfig

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = sorted((ROOT / "deploy").glob("*.toml"))
TEMPLATES = sorted((ROOT / "deploy").glob("rig-*.toml"))


def _check(path: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("ehss-rt")
    return subprocess.run([str(exe), "config", "check", str(path)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def _lines_by_key(path: Path) -> dict[str, str]:
    """'section.key' -> its line, for the keys written in `path`."""
    out, section = {}, ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if line.startswith("[") and not line.startswith("[["):
            section = line.strip("[]").split("]")[0].strip()
        elif "=" in line and not line.startswith("#"):
            out[f"{section}.{line.split('=')[0].strip()}"] = line
    return out


@pytest.mark.slow
@pytest.mark.parametrize("path", DEPLOY, ids=lambda p: p.name)
def test_every_example_config_is_valid_and_complete(path: Path) -> None:
    p = _check(path)
    assert p.returncode == 0, p.stderr
    assert "REQUIRED on a real rig" not in p.stdout


def test_sim_toml_writes_out_every_key_at_its_default() -> None:
    path = ROOT / "deploy" / "sim.toml"
    rep = check(load_config(path), read_toml(path))
    assert rep.defaults == []  # [plant], [nominal], [channel], [blackbox], ... all written
    data = read_toml(path)
    assert {"plant", "nominal", "channel", "blackbox", "sensor", "disturbance"} <= set(data)
    assert set(data["supervisor"]) == set(SupervisorConfig.model_fields)
    cfg = load_config(path).model_dump()
    default = Config().model_dump()
    cfg["reference"]["name"] = default["reference"]["name"]  # the one key it changes
    cfg["rig"]["options"] = default["rig"]["options"]  # the sim backend's, written out
    assert cfg == default


@pytest.mark.parametrize("path", TEMPLATES, ids=lambda p: p.name)
def test_rig_templates_mark_every_required_key_and_default_to_pid(path: Path) -> None:
    lines = _lines_by_key(path)
    for key in REQUIRED:
        assert key in lines, f"{path.name}: {key} not written"
        assert "REQUIRED" in lines[key], f"{path.name}: {key} not marked REQUIRED"
    data = read_toml(path)
    assert set(data["supervisor"]) == set(SupervisorConfig.model_fields)
    assert load_config(path).controller.name == "pid"


@pytest.mark.slow
def test_a_real_rig_file_without_the_machine_keys_fails_naming_them(tmp_path: Path) -> None:
    p = tmp_path / "rig.toml"
    p.write_text('[rig]\nbackend = "can"\n[supervisor]\nstroke_min = -0.05\n')
    res = _check(p)
    assert res.returncode == 1
    assert "supervisor.stroke_max" in res.stderr and "supervisor.stroke_min" not in res.stderr
    assert "nominal.A" in res.stderr and "rig.valve_polarity" in res.stderr
    out = res.stdout
    assert "stroke_min = -0.05\n" in out or "stroke_min = -0.05  #" in out
    assert "stroke_max = 0.1  # default, REQUIRED on a real rig" in out
    assert "u_full_scale = 10.0  # default, REQUIRED" in out  # the backend's own options


@pytest.mark.slow
def test_an_invalid_file_is_exit_2_naming_the_key(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[supervisor]\nvelocity_trip = -1.0\n")
    res = _check(p)
    assert res.returncode == 2 and "supervisor.velocity_trip" in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("path", DEPLOY, ids=lambda p: p.name)
def test_the_effective_config_printed_loads_to_the_same_config(path: Path,
                                                              tmp_path: Path) -> None:  # fmt: skip
    text = _check(path).stdout
    back = tmp_path / "effective.toml"
    back.write_text(text)
    tomllib.loads(text)  # valid TOML
    a, b = load_config(back), load_config(path)
    assert a.model_dump(exclude={"rig": {"options"}}) == b.model_dump(exclude={"rig": {"options"}})
    om = options_model(b.rig.backend)  # the backend's options, every one written out
    assert om is not None and om.model_validate(a.rig.options) == om.model_validate(b.rig.options)
    assert check(load_config(back), read_toml(back)).defaults == []
