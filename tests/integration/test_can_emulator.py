"""The CAN rig emulator behind the driver, in one process over python-can `virtual`:
closed-loop tracking through the real Service, the valve's receive timeout, fault
injection (drop, freeze), lock-step time. (Across processes: test_can_netns.py.)"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest
from ehss_drivers import frames as F
from ehss_drivers.can_rig import ST_EMCY, CanRig
from ehss_drivers.options import parse_options
from ehss_sim.can_emulator import CanEmulator

from ehss_rt.apps.emulator import make_emulator
from ehss_rt.config import Config, config_from_dict
from ehss_rt.rig import Command, RigError
from ehss_rt.service import Service

RATE = 50.0  # in-process: the emulator thread shares the GIL with the loop


def can_config(channel: str, **emulator: Any) -> Config:
    return config_from_dict(
        {
            "rig": {"backend": "can",
                    "options": {"interface": "virtual", "channel": channel,
                                "emulator": emulator}},
            "loop": {"rate_hz": RATE},
            "controller": {"name": "pid", "observer_bandwidth": 40.0},
            "reference": {"name": "exp-sine", "params": {"frequency": 0.25}},
            "channel": {"enabled": False},
        }
    )


class EmuThread:
    def __init__(self, cfg: Config, channel: str, faults: dict[str, Any] | None = None) -> None:
        self.emu: CanEmulator = make_emulator(
            cfg, faults, bus=can.Bus(interface="virtual", channel=channel)
        )
        self.thread = threading.Thread(target=self.emu.run, daemon=True)

    def __enter__(self) -> CanEmulator:
        self.thread.start()
        return self.emu

    def __exit__(self, *exc: object) -> None:
        self.emu.stop()
        self.thread.join(2.0)
        self.emu.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"can-emu-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def service_on_can(channel: str) -> Iterator[tuple[Service, CanEmulator]]:
    cfg = can_config(channel)
    with EmuThread(cfg, channel) as emu:
        svc = Service(cfg)  # finds CanRig through the `can` entry point
        assert isinstance(svc.rig, CanRig)
        svc.start()
        try:
            yield svc, emu
        finally:
            svc.stop()


@pytest.mark.slow
def test_service_tracks_a_reference_through_the_emulator(
    service_on_can: tuple[Service, CanEmulator],
) -> None:
    svc, emu = service_on_can
    assert svc.wait_periods(10)
    svc.call("activate")
    svc.call("load_trajectory", {"spec": svc.config.reference.model_dump(exclude_none=True)})
    svc.call("start")
    assert svc.wait_periods(int(4 * RATE), timeout=20)
    st = svc.status()
    assert st["state"] == "active", st["fault"]
    cols, _ = svc.telemetry.read(svc.telemetry.head - int(2 * RATE), int(2 * RATE))
    e = [abs(v) for v in cols["e"]]
    assert max(e) < 1.5e-3  # 5 mm sine, PID at 50 Hz: converged to well under 1.5 mm
    assert max(cols["x"]) - min(cols["x"]) > 4e-3  # and it really moved (half a sine)
    rig = svc.health()["rig"]
    assert rig["fresh_periods"] > 0.9 * rig["periods"]
    assert emu.stats()["setpoints"] > 0 and not emu.failsafe


def open_rig(channel: str, **opts: Any) -> CanRig:
    rig = CanRig(parse_options({"interface": "virtual", "channel": channel, **opts}), RATE)
    rig.open()
    return rig


def periods(rig: CanRig, n: int, write: bool = True) -> list[str]:
    codes = []
    for _ in range(n):
        t0 = time.perf_counter()
        try:
            rig.read()
        except RigError as exc:
            codes.append(exc.code)
        if write:
            rig.write(Command(u=0.5, enable=True))
        time.sleep(max(0.0, 1.0 / RATE - (time.perf_counter() - t0)))
    return codes


def test_setpoint_timeout_drives_the_spool_to_fail_safe_and_faults(channel: str) -> None:
    cfg = can_config(channel, rx_timeout_s=0.1, failsafe_u=-0.2)
    with EmuThread(cfg, channel) as emu:
        rig = open_rig(channel)
        try:
            assert periods(rig, 10) == []
            assert emu.u_applied == pytest.approx(0.5, abs=0.01)
            codes = periods(rig, 15, write=False)  # setpoints stop: receive timeout
            assert emu.failsafe and emu.u_applied == -0.2
            assert codes[:1] == ["emcy_valve"]
            m = rig.read()
            assert not m.fresh and m.status & ST_EMCY and m.status & F.STATUS_VALVE_FAILSAFE
            # enabled setpoints do not leave fail-safe; a disabled one re-arms the valve
            periods(rig, 3, write=True)
            assert emu.failsafe
            rig.write(Command(u=0.0, enable=False))
            periods(rig, 5, write=True)
            assert not emu.failsafe
            m = rig.read()
            assert m.fresh and m.status == 0
        finally:
            rig.close()


def test_dropped_frames_make_stale_periods(channel: str) -> None:
    cfg = can_config(channel)
    with EmuThread(cfg, channel, {"drop_fraction": 1.0, "faults_after_s": 0.4}):
        rig = open_rig(channel, heartbeat_timeout_s=0.0)
        try:
            assert periods(rig, 10) == []  # 0.2 s of good periods
            # frames dropped from 0.4 s on: each period is reported stale, and the
            # driver raises nothing for it (how many are a fault is the supervisor's)
            assert periods(rig, 20) == []
            assert not rig.read().fresh
            s = rig.stats()
            assert s["stale_periods"] >= 6 and s["frames_missing"] >= 6, s
            assert s["last_missing"] == "position, pressure", s
        finally:
            rig.close()


def test_frozen_position_keeps_its_value_while_the_piston_moves(channel: str) -> None:
    cfg = can_config(channel)
    with EmuThread(cfg, channel, {"freeze": ["position"], "faults_after_s": 0.0}) as emu:
        rig = open_rig(channel)
        try:
            periods(rig, 3)
            x0 = rig.read().x
            periods(rig, 20)  # 0.5 V for 0.4 s: the true piston moves
            assert rig.read().x == x0
            assert abs(emu.plant.y - x0) > 1e-4
        finally:
            rig.close()


def test_lockstep_emulator_advances_one_period_per_sync(channel: str) -> None:
    cfg = can_config(channel, time="lockstep")
    with EmuThread(cfg, channel) as emu:
        rig = open_rig(channel)
        try:
            periods(rig, 25)
            assert emu.count["syncs"] == 25
            assert emu.plant.t == pytest.approx(25 / RATE)
        finally:
            rig.close()


def test_lockstep_emulator_ignores_a_stall_of_the_master(channel: str) -> None:
    """Lock-step time is the SYNCs': a master descheduled for longer than the valve's
    receive timeout (here on purpose) is no missing setpoint, and moves no plant."""
    cfg = can_config(channel, time="lockstep")
    with EmuThread(cfg, channel) as emu:
        rig = open_rig(channel)
        try:
            periods(rig, 10)
            time.sleep(emu.rx_timeout * 4)  # the stall
            periods(rig, 10)
            assert emu.count["failsafe_events"] == 0 and not emu.failsafe
            assert emu.plant.t == pytest.approx(20 / RATE)
        finally:
            rig.close()


@pytest.mark.slow
def test_stopped_heartbeats_fault_the_driver(channel: str) -> None:
    cfg = can_config(channel)
    with EmuThread(cfg, channel, {"stop_heartbeat_after_s": 0.3}):
        rig = open_rig(channel, heartbeat_timeout_s=0.3)
        try:
            codes = periods(rig, int(1.0 * RATE))  # heartbeats stop at 0.3 s, lost at 0.6 s
            assert codes and all(c.startswith("heartbeat_lost_") for c in codes), codes
            assert not rig.read().fresh  # sensor frames still come, but the node is gone
        finally:
            rig.close()


@pytest.mark.slow
def test_heartbeats_stopped_on_demand_fault_the_driver(channel: str) -> None:
    """stop_heartbeats_now (the rig-emulator's SIGUSR2): the loss comes when the test
    asks for it, after a clean start however long that took."""
    cfg = can_config(channel)
    with EmuThread(cfg, channel) as emu:
        # a whole second of heartbeat timeout: the clean part does not depend on this
        # process being scheduled within a few heartbeat periods
        rig = open_rig(channel, heartbeat_timeout_s=1.0)
        try:
            assert periods(rig, int(0.5 * RATE)) == []  # clean while the heartbeats come
            emu.stop_heartbeats_now()
            codes = periods(rig, int(2.5 * RATE))
            assert codes and all(c.startswith("heartbeat_lost_") for c in codes), codes
        finally:
            rig.close()


def test_delayed_sensor_frames_arrive_late_and_leave_periods_stale(channel: str) -> None:
    cfg = can_config(channel)
    # 15 ms late: beyond the 0.6 x 20 ms response window
    with EmuThread(cfg, channel, {"delay_s": 0.015, "faults_after_s": 0.3}):
        rig = open_rig(channel)
        try:
            periods(rig, 5)
            fresh0 = rig.count["fresh_periods"]
            periods(rig, 25)
            s = rig.stats()
            assert s["late"] >= 10 and s["stale_periods"] >= 10, s
            assert s["fresh_periods"] - fresh0 < 20
        finally:
            rig.close()


def test_lockstep_plant_at_a_slow_rate_integrates_in_small_steps(channel: str) -> None:
    """At 20 Hz one lock-step period is 50 ms: one RK4 step that long is beyond its
    stability limit for the plant's 74.8 rad/s (the piston ran off to 1e60 m in 20
    periods). The emulator integrates it in max_step_s steps: the same motion as the
    real-time path's, bounded."""
    data = can_config(channel, time="lockstep").model_dump()
    data["loop"]["rate_hz"] = 20.0
    data["controller"]["observer_bandwidth"] = 20.0
    cfg = config_from_dict(data)
    emu = make_emulator(cfg, None, bus=can.Bus(interface="virtual", channel=channel))
    try:
        assert emu.period == pytest.approx(0.05)
        emu.u_applied = 2.0
        for _ in range(20):
            emu._advance(0.0)
        assert abs(emu.plant.y) < 0.15 and abs(emu.plant.v) < 0.3, (emu.plant.y, emu.plant.v)
        assert emu.plant.t == pytest.approx(1.0)
    finally:
        emu.bus.shutdown()
