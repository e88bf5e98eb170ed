"""The per-period frames packed by struct (ehss_drivers.packed, CanRig's pre-built SYNC
and setpoint, its sensor decode) are byte for byte and value for value what cantools
makes of the same DBC (FrameCodec), over the whole range and past it."""

from __future__ import annotations

import math
import random

import can
import pytest
from ehss_drivers import frames as F
from ehss_drivers.can_rig import CanRig
from ehss_drivers.options import parse_options
from ehss_drivers.packed import PackedFrame

from ehss_rt.rig import Command

CODEC = F.FrameCodec()


class _Recorder:
    """Stands where the bus is: keeps a copy of every frame the rig sends."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(can.Message(arbitration_id=msg.arbitration_id,
                                     data=bytes(msg.data), is_extended_id=False))


def _rig() -> tuple[CanRig, _Recorder]:
    rig = CanRig(parse_options({"interface": "virtual", "channel": "packed-test"}))
    rec = _Recorder()
    rig.bus = rec  # type: ignore[assignment]
    return rig, rec


def test_setpoint_and_sync_bytes_are_cantools() -> None:
    rig, rec = _rig()
    rng = random.Random(3)
    volts = [0.0, -0.0, 1e-9, 10.0, -10.0, 12.5, -40.0, math.nan, math.inf, -math.inf,
             0.005, -0.005, 0.015] + [rng.uniform(-11.0, 11.0) for _ in range(3000)]
    for i, u in enumerate(volts):
        rig.counter = i % 256
        for enable in (True, False):
            rec.sent.clear()
            rig._write(Command(u=u, enable=enable))
            (got,) = rec.sent
            want = (CODEC.setpoint(u * rig._pct_per_volt, True, rig.counter)
                    if enable and math.isfinite(u) else CODEC.setpoint(0.0, False, rig.counter))
            assert (got.arbitration_id, bytes(got.data)) == (want.arbitration_id,
                                                             bytes(want.data)), (u, enable)
    for c in range(256):
        rig._sync.data[0] = c
        assert bytes(rig._sync.data) == bytes(CODEC.sync(c).data)


@pytest.mark.parametrize("kind", F.SENSOR_KINDS)
def test_sensor_values_are_cantools(kind: str) -> None:
    fr = PackedFrame(CODEC.message(kind))
    rng = random.Random(5)
    for _ in range(3000):
        c, st = rng.randrange(256), rng.randrange(256)
        if kind == F.POSITION:
            msg = CODEC.position(rng.uniform(-1.2, 1.2), c, st)
        elif kind == F.PRESSURE:
            msg = CODEC.pressure(rng.uniform(-1e6, 7e7), rng.uniform(0, 6e7), c, st)
        else:
            msg = CODEC.force(rng.uniform(-2e6, 2e6), c, st)
        d = CODEC.decode(msg)
        assert d is not None
        assert fr.unpack(msg.data) == tuple(d.values[n] for n in fr.names)


def test_sensor_frames_read_and_rejected_as_codec_decode_does() -> None:
    """Through CanRig._handle: a good frame sets the sample; a short one is a length
    reject, an out-of-range raw value (P1 > 60 MPa) a range reject, as FrameCodec.decode."""
    rig, _ = _rig()
    rig.counter = 7
    rig._handle(CODEC.position(0.0123, 7, 0))
    rig._handle(CODEC.pressure(3e6, 1.5e6, 7, F.STATUS_TRANSDUCER_FAULT))
    assert rig._got == 3 and rig._x == 12.3 * 1e-3
    assert (rig._p1, rig._p2) == (3.0 * 1e6, 1.5 * 1e6)
    assert rig._sensor_status == F.STATUS_TRANSDUCER_FAULT
    short = can.Message(arbitration_id=CODEC.pressure_id, data=b"\x00" * 5, is_extended_id=False)
    high = can.Message(arbitration_id=CODEC.pressure_id,
                       data=(61000).to_bytes(2, "little") + bytes([0, 0, 7, 0]),
                       is_extended_id=False)
    for msg, reason in ((short, "length"), (high, "range")):
        with pytest.raises(F.FrameError) as info:
            CODEC.decode(msg)
        assert info.value.reason == reason
        before = rig.count[f"rejected_{reason}"]
        rig._handle(msg)
        assert rig.count[f"rejected_{reason}"] == before + 1


def test_a_layout_struct_cannot_hold_is_refused() -> None:
    """A signal that is not byte-aligned is refused by name, not packed wrong."""
    from cantools.database.can import Message, Signal

    m = Message(frame_id=0x10, name="Odd", length=2,
                signals=[Signal("Nibble", start=4, length=4)])
    with pytest.raises(ValueError, match=r"Odd\.Nibble"):
        PackedFrame(m)
