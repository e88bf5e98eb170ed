"""The simulated rig behind the Rig interface: found by name through the entry point,
lock-step advances exactly one period per write, real-time integrates wall-clock time
(a late period shows up in the physics), options validated naming the key."""

from __future__ import annotations

import pytest

from ehss_rt.config import ConfigError, config_from_dict
from ehss_rt.rig import Command, load_backend


def _rig(**options):
    cfg = config_from_dict({"rig": {"backend": "sim", "options": options}})
    return load_backend("sim").from_config(cfg)


class FakeClock:
    """The wall clock a real-time rig integrates, advanced by the test (no sleeping)."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


def _realtime_rig(**options):
    rig = _rig(mode="realtime", **options)
    rig.clock = FakeClock()
    return rig, rig.clock


def test_found_by_name_and_lockstep_one_period_per_write() -> None:
    rig = _rig(mode="lockstep", y0=0.002)
    assert type(rig).__name__ == "SimRig" and rig.mode == "lockstep"
    rig.open()
    m = rig.read()
    assert m.x == pytest.approx(0.002, abs=2e-6) and m.seq == 0 and m.fresh
    cmd = Command(u=1.0, enable=True)
    for _ in range(10):
        rig.write(cmd)
    assert rig.plant.t == pytest.approx(0.010)
    m = rig.read()
    assert m.x > 0.002  # +1 V opens the valve towards +x
    assert m.seq == 1
    rig.write(Command(u=5.0, enable=False))  # enable off: the valve is at null
    assert rig.plant.u == 0.0
    rig.safe_output()
    rig.close()
    with pytest.raises(Exception, match="before open"):
        rig.read()


def test_realtime_integrates_wall_clock_so_a_late_period_moves_the_plant() -> None:
    rig, clock = _realtime_rig()
    rig.open()
    rig.read()
    rig.write(Command(u=2.0, enable=True))
    t0 = rig.plant.t
    clock.sleep(0.02)  # a 20 ms stall of the loop
    rig.read()
    gap = rig.plant.t - t0
    assert gap == pytest.approx(0.02)  # the plant lived through the stall, command held
    assert rig.plant.u == 2.0
    assert rig.stats()["max_gap_ms"] == pytest.approx(20.0)
    assert rig.plant_s > 0.0  # the physics' cost is reported apart


def test_realtime_caps_a_huge_gap() -> None:
    rig, clock = _realtime_rig(max_gap_s=0.01)
    rig.open()
    rig.read()
    t0 = rig.plant.t
    clock.sleep(0.05)
    rig.read()
    assert rig.plant.t - t0 == pytest.approx(0.01)
    assert rig.stats()["gaps_capped"] == 1


def test_auto_follows_the_loop_mode() -> None:
    cfg = config_from_dict({"loop": {"mode": "lockstep"}})
    assert load_backend("sim").from_config(cfg).mode == "lockstep"
    assert load_backend("sim").from_config(config_from_dict({})).mode == "realtime"


@pytest.mark.parametrize(
    ("options", "key"),
    [
        ({"mode": "warp"}, "rig.options.mode"),
        ({"speed": 2}, "rig.options.speed"),
        ({"max_gap_s": 0}, "rig.options.max_gap_s"),
    ],
)
def test_bad_options_name_the_key(options: dict, key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        _rig(**options)
    assert key in str(ei.value)


def test_valve_receive_timeout_nulls_the_spool_after_a_long_stall() -> None:
    rig, clock = _realtime_rig(valve_timeout_s=0.01)
    rig.open()
    rig.read()
    rig.write(Command(u=3.0, enable=True))
    clock.sleep(0.05)  # the loop stalls 50 ms; the valve gives up after 10 ms
    rig.read()
    assert rig.stats()["valve_timeouts"] == 1
    assert rig.plant.u == 0.0
    x = rig.plant.y
    clock.sleep(0.01)
    rig.read()
    assert abs(rig.plant.y - x) < 1e-4  # the spool is at null: the piston has stopped


def test_rig_base_guards_open_closes_once_and_nulls_on_close() -> None:
    """The Rig base's shared behaviour, on the real sim backend: I/O before open is a
    RigError (not_open), the context manager opens and closes, close applies the safe
    output and is idempotent, a closed rig's safe_output does nothing."""
    from ehss_rt.rig import RigError

    rig = _rig(mode="lockstep")
    with pytest.raises(RigError) as ei:
        rig.read()
    assert ei.value.code == "not_open"
    with pytest.raises(RigError):
        rig.write(Command(u=1.0, enable=True))
    with rig:
        assert rig.is_open
        rig.write(Command(u=2.0, enable=True))
        assert rig._u == 2.0
        n = rig.safe_outputs
    assert not rig.is_open and rig._u == 0.0 and rig.safe_outputs == n + 1  # null on close
    rig.close()
    rig.safe_output()
    assert rig.safe_outputs == n + 1  # closed: nothing more reaches the valve
