"""A remote frame (RTR, no data) on the SYNC or setpoint ID is ignored by the rig
emulator, as a real node ignores what it does not serve (one on the SYNC ID must not
stop the emulator's thread; `ehss-rt bench fuzz --can-frames` sends such frames)."""

from __future__ import annotations

import threading
import uuid

import can
from ehss_drivers import frames as F
from ehss_drivers.frames import FrameCodec

from ehss_rt.apps.emulator import make_emulator
from ehss_rt.config import config_from_dict


def test_remote_frames_on_sync_and_setpoint_ids_are_ignored() -> None:
    channel = f"emu-rtr-{uuid.uuid4().hex[:8]}"
    cfg = config_from_dict({"rig": {"backend": "can", "options": {
        "interface": "virtual", "channel": channel}}, "channel": {"enabled": False}})
    emu = make_emulator(cfg, None, bus=can.Bus(interface="virtual", channel=channel))
    th = threading.Thread(target=emu.run, daemon=True)
    probe = can.Bus(interface="virtual", channel=channel)
    codec: FrameCodec = emu.codec  # type: ignore[assignment]
    th.start()
    try:
        for aid in (codec.sync_id, codec.setpoint_id):
            for dlc in (0, 1, 8):
                probe.send(can.Message(arbitration_id=aid, is_remote_frame=True, dlc=dlc,
                                       is_extended_id=False))
        probe.send(codec.sync(7))  # a real SYNC after them is still answered
        kinds = []
        while (msg := probe.recv(1.0)) is not None and F.POSITION not in kinds:
            d = codec.decode(msg)
            if d is not None:
                kinds.append(d.kind)
        assert th.is_alive()
        assert F.POSITION in kinds, kinds
        assert emu.count["syncs"] == 1 and emu.count["setpoints"] == 0
    finally:
        emu.stop()
        th.join(2.0)
        probe.shutdown()
        emu.bus.shutdown()
