"""CanRig against a scripted sensor/valve node on a real python-can `virtual` bus (one
process, two threads): freshness, rejections, faults, null on close, clear start errors.

The node thread answers each SYNC the way a test asks (good, missing, wrong counter,
duplicated, wrong length, out of range, late) with frames built from the same DBC.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import pytest
from ehss_drivers import frames as F
from ehss_drivers.can_rig import ST_BUS_OFF, ST_REJECTS, CanRig
from ehss_drivers.options import parse_options

from ehss_rt.config import ConfigError
from ehss_rt.rig import Command, RigError

RATE = 200.0  # a slow loop: the node thread shares the GIL with the driver


class Node(threading.Thread):
    """Plays the valve + sensor nodes. `mode` decides the answer to each SYNC."""

    def __init__(self, channel: str) -> None:
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.codec = F.FrameCodec()
        self.mode = "good"
        self.x = 0.01
        self.setpoints: list[dict[str, float]] = []
        self.heartbeat = True
        self._halt = threading.Event()
        self.extra: Callable[[int], list[can.Message]] | None = None

    def run(self) -> None:
        next_hb = 0.0
        while not self._halt.is_set():
            now = time.monotonic()
            if self.heartbeat and now >= next_hb:
                next_hb = now + 0.05
                self.bus.send(self.codec.heartbeat("valve"))
                self.bus.send(self.codec.heartbeat("sensor"))
            msg = self.bus.recv(0.01)
            if msg is None:
                continue
            if msg.arbitration_id == self.codec.setpoint_id:
                self.setpoints.append(self.codec.decode(msg).values)
            elif msg.arbitration_id == self.codec.sync_id:
                c = int(self.codec.decode(msg).values["SyncCounter"])
                for out in self.answer(c):
                    self.bus.send(out)

    def answer(self, c: int) -> list[can.Message]:
        cd, mode = self.codec, self.mode
        pos, prs = cd.position(self.x, c), cd.pressure(11e6, 10e6, c)
        if mode == "good":
            out = [pos, prs]
        elif mode == "silent":
            out = []
        elif mode == "no_pressure":
            out = [pos]
        elif mode == "old_counter":
            out = [cd.position(self.x, c - 1), cd.pressure(11e6, 10e6, c - 1)]
        elif mode == "bad_counter":
            out = [cd.position(self.x, c + 100), prs, pos]
        elif mode == "repeated":
            out = [pos, prs, cd.position(self.x + 0.001, c)]
        elif mode == "short":
            out = [can.Message(arbitration_id=cd.position_id, data=b"\x00\x01",
                               is_extended_id=False), pos, prs]
        elif mode == "out_of_range":
            out = [can.Message(arbitration_id=cd.position_id,
                               data=b"\xff\xff\xff\x7f" + bytes([c, 0]), is_extended_id=False),
                   pos, prs]
        elif mode == "unknown":
            out = [can.Message(arbitration_id=0x555, data=b"\x01", is_extended_id=False), pos, prs]
        elif mode == "bus_off":  # SocketCAN error frame, class CAN_ERR_BUSOFF
            out = [pos, prs, can.Message(arbitration_id=0x040, is_error_frame=True,
                                         data=bytes(8), is_extended_id=False)]
        elif mode == "restarted":  # CAN_ERR_RESTARTED: the controller is back
            out = [pos, prs, can.Message(arbitration_id=0x100, is_error_frame=True,
                                         data=bytes(8), is_extended_id=False)]
        elif mode == "error_frames":  # e.g. CAN_ERR_PROT: protocol violations
            out = [pos, prs, can.Message(arbitration_id=0x008, is_error_frame=True,
                                         data=bytes(8), is_extended_id=False)]
        elif mode == "emcy":
            out = [pos, prs, cd.emcy("valve", F.EMCY_HARDWARE, 0x01)]
        else:
            raise ValueError(mode)
        return out

    def stop(self) -> None:
        self._halt.set()
        self.join(2.0)
        self.bus.shutdown()


@pytest.fixture
def channel() -> str:
    return f"can-test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def node(channel: str) -> Iterator[Node]:
    n = Node(channel)
    n.start()
    yield n
    n.stop()


def make_rig(channel: str, **opts: object) -> CanRig:
    o = parse_options({"interface": "virtual", "channel": channel, **opts})
    return CanRig(o, rate_hz=RATE)


def cycle(rig: CanRig, n: int, u: float = 1.0) -> list[tuple[bool, int, str | None]]:
    """n periods of read + write; (fresh, status, RigError code or None) per period."""
    out = []
    cmd = Command(u=u, enable=True)
    for _ in range(n):
        t0 = time.perf_counter()
        code = None
        try:
            m = rig.read()
            fresh, status = m.fresh, m.status
        except RigError as exc:
            code, fresh, status = exc.code, False, -1
        rig.write(cmd)
        out.append((fresh, status, code))
        time.sleep(max(0.0, 1.0 / RATE - (time.perf_counter() - t0)))
    return out


def test_good_periods_are_fresh_and_scaled(node: Node, channel: str) -> None:
    # the node thread answers when it gets the CPU: at the default wait (0.6 periods)
    # 11 of 40 periods went stale at load ~12. The test is about function, so the driver
    # waits up to 1 s for each answer (response_timeout_s, as in the lock-step harness):
    # every period that got its answer is fresh, none fails
    rig = make_rig(channel, response_timeout_s=1.0)
    rig.open()
    try:
        res = cycle(rig, 40)
        assert [f for f, _, _ in res] == [True] * 40 and all(c is None for _, _, c in res), res
        m = rig.read()
        assert m.x == pytest.approx(0.01, abs=1e-6)
        assert m.p1 == pytest.approx(11e6, abs=1e3) and m.p2 == pytest.approx(10e6, abs=1e3)
        assert math.isnan(m.force)
        # setpoint on the wire: 1 V of 10 V full scale = 10 %, enabled
        sp = [v for v in node.setpoints if v["Enable"] == 1]
        assert sp and sp[-1]["SpoolCommand"] == pytest.approx(10.0)
        s = rig.stats()
        assert s["rejected_counter"] == 0 and s["unknown_ids"] == 0
    finally:
        rig.close()


def test_missing_frames_make_each_period_stale_and_raise_nothing(
    node: Node, channel: str
) -> None:
    """The driver reports each period's freshness; how many stale periods in a row are
    a fault is the supervisor's alone (max_stale_periods): no RigError, no status bit."""
    rig = make_rig(channel)
    rig.open()
    try:
        cycle(rig, 10)
        node.mode = "no_pressure"
        res = cycle(rig, 20)
        assert not any(f for f, _, _ in res[1:]), res  # the first may race the switch
        assert [c for _, _, c in res if c] == [], res
        assert all(st == 0 for _, st, _ in res[1:]), res
        s = rig.stats()
        assert s["frames_missing"] >= 19 and s["last_missing"] == "pressure", s
        assert "settled" not in s and "stale" not in s["conditions"], s
        node.mode = "good"
        res = cycle(rig, 5)
        assert res[-1][0] is True  # fresh again once the frames are back
    finally:
        rig.close()


def test_stale_limit_is_refused_with_the_supervisor_key() -> None:
    with pytest.raises(ConfigError, match=r"rig\.options\.stale_limit: .*max_stale_periods"):
        parse_options({"stale_limit": 5})


@pytest.mark.parametrize("mode", ["old_counter", "repeated"])
def test_late_and_repeated_counters_make_the_period_stale(
    node: Node, channel: str, mode: str
) -> None:
    rig = make_rig(channel)
    rig.open()
    try:
        cycle(rig, 3)
        node.mode = mode
        # 8 periods: a period's duplicate lands in the next one's drain (the last one's
        # after the run) and the first may race the mode switch: >= 6 rejects, 5 fault
        res = cycle(rig, 8)
        s = rig.stats()
        if mode == "old_counter":
            assert not any(f for f, _, _ in res), res
            assert s["late"] >= 6
        else:
            # the duplicate lands after the period's sample: rejected, and repeated
            # rejections fault (reject_limit 5)
            assert s["rejected_repeated"] >= 5
            assert "rejects" in [c for _, _, c in res if c], res
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("mode", "counter"),
    [("short", "rejected_length"), ("out_of_range", "rejected_range"),
     ("bad_counter", "rejected_counter")],
)
def test_bad_frames_are_rejected_counted_and_fault_when_repeated(
    node: Node, channel: str, mode: str, counter: str
) -> None:
    rig = make_rig(channel, reject_limit=4, reject_window=100)
    rig.open()
    try:
        cycle(rig, 3)
        node.mode = mode
        res = cycle(rig, 8)
        s = rig.stats()
        assert s[counter] >= 4
        codes = [c for _, _, c in res if c]
        assert codes[:1] == ["rejects"], res
        # while rejections keep coming the status bit stays set: the supervisor faults
        assert any(st > 0 and st & ST_REJECTS for _, st, _ in res)
    finally:
        rig.close()


def test_unknown_ids_are_ignored_and_counted(node: Node, channel: str) -> None:
    rig = make_rig(channel, reject_limit=2)
    rig.open()
    try:
        node.mode = "unknown"
        res = cycle(rig, 20)
        assert all(c is None for _, _, c in res)
        assert sum(f for f, _, _ in res) >= 16
        assert rig.stats()["unknown_ids"] >= 16
    finally:
        rig.close()


def test_emergency_from_the_valve_faults_and_keeps_sample_stale(node: Node, channel: str) -> None:
    rig = make_rig(channel)
    rig.open()
    try:
        cycle(rig, 3)
        node.mode = "emcy"
        res = cycle(rig, 4)
        assert [c for _, _, c in res if c] == ["emcy_valve"]
        assert not res[-1][0]
    finally:
        rig.close()


def test_bus_off_faults_until_the_controller_restarts(node: Node, channel: str) -> None:
    rig = make_rig(channel)
    rig.open()
    try:
        cycle(rig, 3)
        node.mode = "bus_off"
        res = cycle(rig, 4)
        assert [c for _, _, c in res if c] == ["bus_off"]
        assert not res[-1][0] and res[-1][1] & ST_BUS_OFF
        node.mode = "restarted"
        cycle(rig, 2)
        node.mode = "good"
        res = cycle(rig, 3)
        assert res[-1] == (True, 0, None)
    finally:
        rig.close()


def test_repeated_error_frames_are_a_bus_error_fault(node: Node, channel: str) -> None:
    rig = make_rig(channel, bus_error_limit=3)
    rig.open()
    try:
        cycle(rig, 3)
        node.mode = "error_frames"
        res = cycle(rig, 6)
        assert "bus_error" in [c for _, _, c in res if c], res
        assert rig.stats()["error_frames"] >= 3
    finally:
        rig.close()


def test_lost_heartbeat_faults(node: Node, channel: str) -> None:
    rig = make_rig(channel, heartbeat_timeout_s=0.15)
    rig.open()
    try:
        cycle(rig, 5)
        node.heartbeat = False
        with pytest.raises(RigError) as e:
            for _ in range(int(0.4 * RATE)):
                rig.read()
                time.sleep(1.0 / RATE)
        assert e.value.code.startswith("heartbeat_lost_")
        assert "no valve heartbeat" in str(e.value) and "no sensor heartbeat" in str(e.value)
        m = rig.read()  # the condition lasts: stale sample, status bit, no new raise
        assert not m.fresh and m.status
    finally:
        rig.close()


def test_nan_command_and_close_put_null_on_the_bus(node: Node, channel: str) -> None:
    rig = make_rig(channel)
    rig.open()
    cycle(rig, 3, u=5.0)
    rig.read()
    rig.write(Command(u=math.nan, enable=True))
    rig.close()
    rig.close()  # safe twice
    time.sleep(0.1)
    sp = node.setpoints
    assert any(v["Enable"] == 1 and v["SpoolCommand"] == pytest.approx(50.0) for v in sp)
    assert sp[-1]["Enable"] == 0 and sp[-1]["SpoolCommand"] == 0.0  # close: null
    assert sp[-2]["Enable"] == 0 and sp[-2]["SpoolCommand"] == 0.0  # NaN: null


def test_nothing_but_rig_error_leaves_read_when_the_bus_dies(node: Node, channel: str) -> None:
    rig = make_rig(channel, bus_error_limit=3, reject_window=50)
    rig.open()
    cycle(rig, 2)
    rig.bus.shutdown()  # the interface vanishes under the driver
    res = cycle(rig, 6)
    assert "bus_error" in [c for _, _, c in res if c], res
    rig.close()


def test_missing_bus_or_interface_is_one_error_naming_the_key() -> None:
    rig = CanRig(parse_options({"interface": "socketcan", "channel": "nosuchcan9"}))
    with pytest.raises(RigError, match=r"rig\.options\.channel") as e:
        rig.open()
    assert e.value.code == "bus_open" and "nosuchcan9" in str(e.value)
    rig = CanRig(parse_options({"interface": "no_such_interface"}))
    with pytest.raises(RigError, match=r"rig\.options\.interface"):
        rig.open()
    with pytest.raises(ConfigError, match=r"rig\.options\.reject_limit"):
        parse_options({"reject_limit": 0})


def test_udp_multicast_outside_a_private_netns_is_refused() -> None:
    rig = CanRig(parse_options({"interface": "udp_multicast"}))
    try:
        rig.open()
    except RigError as exc:
        assert "rig.options.interface" in str(exc) and "netns" in str(exc)
    else:  # only possible if this namespace routes the group to lo
        rig.close()
        pytest.skip("the multicast group routes via lo here: nothing to refuse")
