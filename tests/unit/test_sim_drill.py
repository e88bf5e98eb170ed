"""The sim rig's fault drill: a file arms the one injection seam (SimRig.inject, a SimFault)
for one sample (or ten stale ones), then the samples are good again; the supervisor sees
the fault, the plant is untouched."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import pytest
from ehss_sim.sim_rig import SimRig
from ehss_sim.sim_rig_faults import SimFault

from ehss_rt.config import ConfigError, config_from_dict
from ehss_rt.rig import Command


def rig_with_drill(path: Path) -> SimRig:
    cfg = config_from_dict({"loop": {"mode": "lockstep"},
                            "rig": {"backend": "sim", "options": {"fault_file": str(path)}}})
    rig = SimRig.from_config(cfg)
    rig.open()
    return rig


Sample = tuple[float, float, bool, int, int]


def run(rig: SimRig, n: int) -> list[Sample]:
    out = []
    for _ in range(n):
        m = rig.read()
        out.append((m.x, m.p1, m.fresh, m.status, m.seq))
        rig.write(Command(0.0, False))
    return out


STROKE = 0.1  # default plant half-stroke is well inside this


@pytest.mark.parametrize(("word", "kind", "spoiled", "bad"), [
    ("nan", "nan", 1, lambda s: math.isnan(s[0])),
    ("out_of_range", "x_range", 1, lambda s: s[0] > 0.4),
    ("stale", "missing", 10, lambda s: not s[2]),
    ("status", "status", 1, lambda s: s[3] == 0x10),
    ("no-such-word", "nan", 1, lambda s: math.isnan(s[0])),  # never silently nothing
])
def test_a_drill_arms_the_sim_fault_for_its_samples_once(
        tmp_path: Path, word: str, kind: str, spoiled: int,
        bad: Callable[[Sample], bool]) -> None:
    f = tmp_path / "drill"
    rig = rig_with_drill(f)
    assert not any(bad(s) for s in run(rig, 250))
    f.write_text(word + "\n")
    armed: list[SimFault] = []
    inject = rig.inject  # the real seam, its faults kept to look at

    def record(kind: str, value: float = 0.0, samples: int = 0) -> SimFault:
        armed.append(inject(kind, value, samples))
        return armed[-1]

    rig.inject = record  # type: ignore[method-assign]
    samples = run(rig, 300)
    assert [a.kind for a in armed] == [kind]  # the drill went through SimRig.inject
    hits = [i for i, s in enumerate(samples) if bad(s)]
    assert len(hits) == spoiled and hits == list(range(hits[0], hits[0] + spoiled))
    assert hits[0] < rig.drill.check_every + 1  # noticed within one check interval
    assert rig.fault is None and armed[0].spent and armed[0].first_read == 250 + hits[0]
    assert not f.exists() and rig.stats()["drills"] == 1
    last = samples[-1]
    assert last[2] and last[3] == 0 and math.isfinite(last[0]) and abs(last[0]) < STROKE
    assert last[4] > samples[hits[-1]][4]  # the counter advances again after a stale drill


def test_a_bounded_injection_ends_by_itself_and_flags_are_restored() -> None:
    rig = SimRig.from_config(config_from_dict({"loop": {"mode": "lockstep"},
                                               "rig": {"backend": "sim"}}))
    rig.open()
    f = rig.inject("status", 0x20, samples=3)
    s = run(rig, 6)
    assert [x[3] for x in s] == [0x20] * 3 + [0] * 3 and f.spent and rig.fault is None
    with pytest.raises(ValueError, match="stuck_valve"):
        rig.inject("stuck_valve", 2.0, samples=5)  # a valve fault is not a sample count


def test_no_drill_option_no_drill_and_bad_option_named() -> None:
    rig = SimRig.from_config(config_from_dict({"rig": {"backend": "sim"}}))
    assert rig.drill is None and "drills" not in rig.stats()
    with pytest.raises(ConfigError, match=r"rig\.options\.fault_file"):
        SimRig.from_config(config_from_dict({"rig": {"backend": "sim",
                                                     "options": {"fault_file": 3}}}))
