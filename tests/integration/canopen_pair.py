"""The CANopen emulator on a thread and a CanopenRig, both on one python-can ``virtual``
channel, for the in-process CANopen tests."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
from ehss_drivers.canopen_rig import CanopenRig
from ehss_sim.canopen_emulator import CanopenEmulator

from ehss_rt.apps.emulator_canopen import make_canopen_emulator
from ehss_rt.config import Config, config_from_dict
from ehss_rt.rig import Command, RigError

_channels = itertools.count()


def config(channel: str, **options: Any) -> Config:
    opts = {"interface": "virtual", "channel": channel, "response_timeout_s": 0.02,
            "heartbeat_timeout_s": 2.0, "rpdo_timeout_ms": 2000, "bootup_timeout_s": 2.0,
            "sdo_timeout_s": 1.0, "consumer_heartbeat_ms": 2000, **options}
    return config_from_dict({"rig": {"backend": "canopen", "options": opts},
                             "loop": {"rate_hz": 100.0}}, "test")


class Pair:
    """The emulator on a thread, a CanopenRig in the test; both on one virtual channel."""

    def __init__(self, **emulator: Any) -> None:
        self.channel = f"canopen-test-{next(_channels)}"
        opts = emulator.pop("options", {})
        both = emulator.pop("both", {})  # options of both ends (the bus layout)
        self.cfg = config(self.channel, emulator=emulator, **opts, **both)
        # the emulator plays the default node ids whatever the rig's options expect
        emu_cfg = config(self.channel, emulator=emulator,
                         **{k: v for k, v in opts.items() if k != "nodes"}, **both)
        self.emu: CanopenEmulator = make_canopen_emulator(
            emu_cfg, bus=can.Bus(interface="virtual", channel=self.channel))
        self.thread = threading.Thread(target=self.emu.run, args=(60.0,), daemon=True)
        self.thread.start()
        time.sleep(0.05)
        self.rig = CanopenRig.from_config(self.cfg)
        self.cmd = Command()

    def periods(self, n: int, u: float = 0.0, enable: bool = False) -> list[RigError]:
        errors = []
        self.cmd.u, self.cmd.enable = u, enable
        for _ in range(n):
            try:
                self.rig.read()
                self.rig.write(self.cmd)
            except RigError as exc:
                errors.append(exc)
            time.sleep(0.002)
        return errors

    def until_clear(self, seconds: float = 3.0) -> list[str]:
        """Periods until the driver's conditions clear (the emulator's thread answers a
        reset when it gets the CPU: timing is not under test), at most `seconds`."""
        deadline = time.monotonic() + seconds
        self.periods(10)
        while (cond := self.rig.stats()["conditions"]) and time.monotonic() < deadline:
            self.periods(5)
        return cond

    def close(self) -> None:
        self.rig.close()
        self.emu.stop()
        self.thread.join(5)
        self.emu.bus.shutdown()


def pairs() -> Iterator[Any]:
    """The body of a ``pair_factory`` fixture: make(**emulator) -> Pair, all closed after."""
    made: list[Pair] = []

    def make(**emulator: Any) -> Pair:
        p = Pair(**emulator)
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


