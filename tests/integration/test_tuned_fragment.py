"""`ehss-rt tune --config RIG` writes the rig's gains as a [controller.tuned] fragment
beside the config, never into the package; `serve` and the offline runs read it for the
-tuned laws; without one the package's gains (tuned on the paper's plant) stay the
defaults."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ehss_rt.apps.study import tuned_gains_path
from ehss_rt.config import ConfigError, load_config
from ehss_rt.controllers import load_tuned_gains, make_controller

RIG = """
[loop]
mode = "lockstep"
[controller]
name = "dsc-tuned"
tuned_gains = "rig.tuned.toml"
"""


def _ehss_rt(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """The installed console script, as a user runs it."""
    exe = Path(sys.executable).with_name("ehss-rt")
    return subprocess.run([str(exe), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)  # fmt: skip


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.slow
def test_tune_writes_the_fragment_beside_the_config_and_serve_reads_it(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    package = _digest(tuned_gains_path())
    # before tuning: the named fragment is not written yet, the package's gains and a note
    ctrl = make_controller("dsc-tuned", load_config(rig), 1e-3)
    assert "not written yet" in ctrl.gains_source
    p = _ehss_rt("tune", "--config", str(rig), "--controllers", "dsc,pid", "--n-init", "2",
                 "--rounds", "1", "--batch", "2", "--duration-scale", "0.05", "--jobs", "1",
                 "--quiet", cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    frag = tmp_path / "rig.tuned.toml"
    assert f"written: {frag}" in p.stdout and "serve reads it" in p.stdout
    assert _digest(tuned_gains_path()) == package  # the package's data untouched
    text = frag.read_text()
    assert text.startswith("# made by: ehss-rt tune --config")
    tuned = tomllib.loads(text)["controller"]["tuned"]
    assert set(tuned) == {"made_by", "pid", "dsc"}
    cfg = load_config(rig)
    for law, key, gain in (("dsc-tuned", "dsc", "k3"), ("pid-tuned", "pid", "kp"),
                           ("proposed-tuned", "dsc", "k1")):  # fmt: skip
        ctrl = make_controller(law, cfg, 1e-3)
        assert f"[controller.tuned.{key}]" in ctrl.gains_source
        assert getattr(ctrl.gains, gain) == tuned[key][gain]
    # serve runs the law on them and says where they came from
    p = _ehss_rt("serve", "--config", str(rig), "--duration", "0.3", "--no-channel", "--json",
                 cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "[controller.tuned.dsc]" in p.stderr


def test_without_a_fragment_the_tuned_laws_keep_the_package_gains(tmp_path: Path) -> None:
    cfg = load_config(None)
    ctrl = make_controller("dsc-tuned", cfg, 1e-3)
    stored, _ = load_tuned_gains("dsc")
    assert stored is not None and ctrl.gains.k1 == stored["k1"]
    assert ctrl.gains_source.startswith("tuned (tuned_gains.json")


def test_a_fragment_with_other_sections_is_refused_naming_it(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG)
    (tmp_path / "rig.tuned.toml").write_text("[supervisor]\nu_max = 10.0\n")
    with pytest.raises(ConfigError, match=r"rig\.tuned\.toml: a tuned-gains fragment"):
        load_config(rig)
    (tmp_path / "rig.tuned.toml").write_text("[controller.tuned.dsc]\nk1 = -3.0\n")
    with pytest.raises(ConfigError, match=r"controller\.tuned\.dsc\.k1"):
        load_config(rig)


@pytest.mark.slow
def test_tune_refuses_to_write_the_package_data(tmp_path: Path) -> None:
    p = _ehss_rt("tune", "--out", str(tuned_gains_path()), "--n-init", "1", "--rounds", "0",
                 "--quiet", cwd=tmp_path)  # fmt: skip
    assert p.returncode == 2 and "paper's plant" in p.stderr
