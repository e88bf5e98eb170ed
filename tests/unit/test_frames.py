"""The DBC-described frames: scaling, resolution, ranges, rejection reasons, node ids,
bus load. Checked against cantools' own reading of the DBC and hand-computed bytes."""

from __future__ import annotations

import math

import can
import pytest
from ehss_drivers import frames as F
from ehss_drivers.options import parse_options
from hypothesis import given
from hypothesis import strategies as st

from ehss_rt.config import ConfigError


@pytest.fixture(scope="module")
def codec() -> F.FrameCodec:
    return F.FrameCodec()


def test_dbc_describes_every_frame_with_canopen_ids(codec: F.FrameCodec) -> None:
    db = F.load_dbc()
    names = {m.name for m in db.messages}
    assert {"SYNC", "ValveSetpoint", "SensorPosition", "SensorPressure", "SensorForce"} <= names
    assert {f"Heartbeat_{r}" for r in ("Controller", "Valve", "Sensor")} <= names
    assert {f"EMCY_{r}" for r in ("Controller", "Valve", "Sensor")} <= names
    # default node ids: controller 1, valve 2, sensor 3 -> CANopen COB-IDs
    assert codec.sync_id == 0x080
    assert codec.setpoint_id == 0x202  # RPDO1 of node 2
    assert (codec.position_id, codec.pressure_id, codec.force_id) == (0x183, 0x283, 0x383)
    assert codec.ids["heartbeat_valve"] == 0x702
    assert codec.ids["emcy_sensor"] == 0x083


def test_resolution_meets_the_issue(codec: F.FrameCodec) -> None:
    db = F.load_dbc()
    pos = db.get_message_by_name("SensorPosition").get_signal_by_name("Position")
    assert pos.unit == "mm" and pos.scale <= 0.001  # <= 1 um
    pm = db.get_message_by_name("SensorPressure")
    for name in ("P1", "P2"):
        s = pm.get_signal_by_name(name)
        assert s.unit == "MPa" and s.scale <= 0.01  # <= 0.01 MPa
    sp = db.get_message_by_name("ValveSetpoint").get_signal_by_name("SpoolCommand")
    assert (sp.minimum, sp.maximum, sp.unit) == (-100, 100, "%")


def test_position_bytes_by_hand(codec: F.FrameCodec) -> None:
    # 12.345 mm -> raw 12345 = 0x3039, little endian int32; counter 7; status 0
    msg = codec.position(0.012345, 7, 0)
    assert msg.arbitration_id == 0x183 and not msg.is_extended_id
    assert bytes(msg.data) == bytes([0x39, 0x30, 0x00, 0x00, 0x07, 0x00])
    # negative: -1 um -> raw -1 -> ff ff ff ff
    assert bytes(codec.position(-1e-6, 0).data)[:4] == b"\xff\xff\xff\xff"


def test_setpoint_scaling_enable_counter(codec: F.FrameCodec) -> None:
    msg = codec.setpoint(-50.0, True, 300)  # counter wraps mod 256
    d = codec.decode(msg)
    assert d is not None and d.kind == F.SETPOINT
    assert d.values["SpoolCommand"] == pytest.approx(-50.0)
    assert d.values["Enable"] == 1 and d.values["SetpointCounter"] == 300 % 256
    # raw: -5000 = 0xEC78 little endian, enable bit 16, counter byte 3
    assert bytes(msg.data) == bytes([0x78, 0xEC, 0x01, 44])


def test_setpoint_never_carries_nan_or_overrange(codec: F.FrameCodec) -> None:
    d = codec.decode(codec.setpoint(math.nan, True, 1))
    assert d.values["SpoolCommand"] == 0.0 and d.values["Enable"] == 0
    assert codec.decode(codec.setpoint(250.0, True, 1)).values["SpoolCommand"] == 100.0
    assert codec.decode(codec.setpoint(-1e9, True, 1)).values["SpoolCommand"] == -100.0


@given(
    x=st.floats(-0.999, 0.999),
    p1=st.floats(0.0, 59e6),
    p2=st.floats(0.0, 59e6),
    c=st.integers(0, 255),
)
def test_sensor_round_trip_within_resolution(x: float, p1: float, p2: float, c: int) -> None:
    codec = F.FrameCodec()
    dp = codec.decode(codec.position(x, c))
    assert abs(dp.values["Position"] * 1e-3 - x) <= 0.5e-6 + 1e-12
    assert F.counter_of(dp) == c and F.status_of(dp) == 0
    dq = codec.decode(codec.pressure(p1, p2, c))
    assert abs(dq.values["P1"] * 1e6 - p1) <= 0.5e3 + 1e-6
    assert abs(dq.values["P2"] * 1e6 - p2) <= 0.5e3 + 1e-6


def test_saturated_sensor_value_sets_over_range(codec: F.FrameCodec) -> None:
    d = codec.decode(codec.pressure(70e6, 1e6, 3))
    assert d.values["P1"] == 60.0 and F.status_of(d) & F.STATUS_OVER_RANGE


def test_unknown_id_is_none(codec: F.FrameCodec) -> None:
    assert codec.decode(can.Message(arbitration_id=0x123, data=b"\x00", is_extended_id=False)) \
        is None
    assert codec.kind_of(0x183) == (F.POSITION, "sensor")
    assert codec.kind_of(0x7FF) is None


def test_wrong_length_is_rejected(codec: F.FrameCodec) -> None:
    bad = can.Message(arbitration_id=0x183, data=b"\x01\x02\x03", is_extended_id=False)
    with pytest.raises(F.FrameError) as e:
        codec.decode(bad)
    assert e.value.reason == "length" and e.value.kind == F.POSITION


def test_out_of_range_raw_value_is_rejected(codec: F.FrameCodec) -> None:
    # raw 0x7fffffff = 2147483.647 mm, far outside [-1000, 1000] mm
    bad = can.Message(arbitration_id=0x183, data=b"\xff\xff\xff\x7f\x01\x00",
                      is_extended_id=False)
    with pytest.raises(F.FrameError) as e:
        codec.decode(bad)
    assert e.value.reason == "range"
    # P1 raw 0xffff = 65.535 MPa > 60 MPa
    bad = can.Message(arbitration_id=0x283, data=b"\xff\xff\x00\x10\x01\x00",
                      is_extended_id=False)
    with pytest.raises(F.FrameError) as e:
        codec.decode(bad)
    assert e.value.reason == "range"


def test_node_ids_from_config_move_the_cob_ids() -> None:
    opts = parse_options({"interface": "virtual", "nodes": {"controller": 5, "valve": 16,
                                                           "sensor": 32}})
    c = F.FrameCodec(opts.nodes.controller, opts.nodes.valve, opts.nodes.sensor)
    assert c.setpoint_id == 0x200 + 16
    assert (c.position_id, c.pressure_id) == (0x180 + 32, 0x280 + 32)
    assert c.ids["heartbeat_controller"] == 0x705 and c.ids["emcy_valve"] == 0x090
    assert c.sync_id == 0x080
    d = c.decode(c.position(0.001, 9))
    assert d.kind == F.POSITION and d.role == "sensor"


def test_bad_node_ids_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"rig\.options\.nodes"):
        parse_options({"nodes": {"valve": 1}})  # same as controller
    with pytest.raises(ConfigError, match=r"rig\.options\.nodes\.sensor"):
        parse_options({"nodes": {"sensor": 200}})
    with pytest.raises(ConfigError, match=r"rig\.options\.bogus"):
        parse_options({"bogus": 1})


def test_frame_bits_worst_case_stuffing() -> None:
    # classic 11-bit frame: 47 + 8n bits, plus floor((34 + 8n - 1) / 4) stuff bits
    assert F.frame_bits(0, worst_case_stuffing=False) == 47
    assert F.frame_bits(8, worst_case_stuffing=False) == 111
    assert F.frame_bits(8) == 111 + 24  # the textbook 135-bit worst case
    assert F.frame_bits(1) == 55 + 10


def test_bus_load_at_1mbit_1khz(codec: F.FrameCodec) -> None:
    load = F.bus_load(1000.0, 1_000_000, use_force=False, codec=codec)
    # SYNC(1 B) 65 + setpoint(4 B) 95 + position(6 B) 115 + pressure(6 B) 115 = 390 bits
    assert load["bits_per_period"] == 65 + 95 + 115 + 115
    # + 3 heartbeats (1 B, 65 bits) at 10 Hz
    assert load["bits_per_second"] == pytest.approx(390_000 + 3 * 65 * 10)
    assert load["load"] == pytest.approx(0.39195)
    with_force = F.bus_load(1000.0, 1_000_000, use_force=True, codec=codec)
    assert with_force["bits_per_period"] == 390 + 115
