"""The sim rig's fault drill: a file spoils one sample (or ten stale ones), then the
samples are good again; the supervisor sees the fault, the plant is untouched."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import pytest
from ehss_sim.sim_rig import SimRig

from ehss_rt.config import ConfigError, config_from_dict
from ehss_rt.rig import Command


def rig_with_drill(path: Path) -> SimRig:
    cfg = config_from_dict({"loop": {"mode": "lockstep"},
                            "rig": {"backend": "sim", "options": {"fault_file": str(path)}}})
    rig = SimRig.from_config(cfg)
    rig.open()
    return rig


Sample = tuple[float, float, bool, int]


def run(rig: SimRig, n: int) -> list[Sample]:
    out = []
    for _ in range(n):
        m = rig.read()
        out.append((m.x, m.p1, m.fresh, m.status))
        rig.write(Command(0.0, False))
    return out


@pytest.mark.parametrize(("word", "spoiled", "bad"), [
    ("nan", 1, lambda s: math.isnan(s[1])),
    ("out_of_range", 1, lambda s: s[0] == 0.5),
    ("stale", 10, lambda s: not s[2]),
    ("status", 1, lambda s: s[3] == 0x10),
])
def test_a_drill_spoils_its_samples_once(tmp_path: Path, word: str, spoiled: int,
                                         bad: Callable[[Sample], bool]) -> None:
    f = tmp_path / "drill"
    rig = rig_with_drill(f)
    assert not any(bad(s) for s in run(rig, 250))
    f.write_text(word + "\n")
    samples = run(rig, 300)
    hits = [i for i, s in enumerate(samples) if bad(s)]
    assert len(hits) == spoiled and hits == list(range(hits[0], hits[0] + spoiled))
    assert hits[0] < rig.drill.check_every + 1  # noticed within one check interval
    assert not f.exists() and rig.stats()["drills"] == 1
    last = samples[-1]
    assert last[2] and last[3] == 0 and math.isfinite(last[1]) and abs(last[0]) < 0.01


def test_no_drill_option_no_drill_and_bad_option_named() -> None:
    rig = SimRig.from_config(config_from_dict({"rig": {"backend": "sim"}}))
    assert rig.drill is None and "drills" not in rig.stats()
    with pytest.raises(ConfigError, match=r"rig\.options\.fault_file"):
        SimRig.from_config(config_from_dict({"rig": {"backend": "sim",
                                                     "options": {"fault_file": 3}}}))
