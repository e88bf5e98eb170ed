"""Helpers for the service tests: a lock-step service on the real simulated rig, and a
SimRig subclass that can be told to fail (a test double of a failing backend: the plant
behind it is the real one)."""

from __future__ import annotations

import time
from typing import Any

from ehss_sim.sim_rig import SimRig

from ehss_rt.config import config_from_dict
from ehss_rt.rig import Measurement, RigError
from ehss_rt.service import Service


class FaultyRig(SimRig):
    """The real sim rig; from read number `arm_at` on it misbehaves as `mode` says:
    read_raises, write_raises, out_of_range, nan, stale, status, slow (sleep in read)."""

    # not `mode`: that is SimRig's lockstep/realtime switch (shadowing it froze the plant)
    fault_mode: str = ""
    arm_at: int = -1
    slow_s: float = 0.003
    slow_periods: int = 1 << 30
    failed_at: int = -1

    def arm(self, mode: str, ahead: int = 20, **kw: Any) -> int:
        for k, v in kw.items():
            setattr(self, k, v)
        self.arm_at = self.reads + ahead
        self.fault_mode = mode
        return self.arm_at

    def _armed(self, n: int) -> bool:
        return self.fault_mode != "" and 0 <= self.arm_at <= n

    def read(self) -> Measurement:
        n = self.reads  # index of this read == loop period
        m = super().read()
        if not self._armed(n):
            return m
        if self.failed_at < 0:
            self.failed_at = n
        mode = self.fault_mode
        if mode == "read_raises":
            raise RigError("io", f"injected read failure at read {n}")
        if mode == "out_of_range":
            m.x = 0.5
        elif mode == "nan":
            m.p1 = float("nan")
        elif mode == "stale":
            m.fresh = False
        elif mode == "status":
            m.status = 0x10
        elif mode == "slow" and n < self.arm_at + self.slow_periods:
            time.sleep(self.slow_s)
        return m

    def write(self, command: Any) -> None:
        if self.fault_mode == "write_raises" and self._armed(self.reads - 1):
            if self.failed_at < 0:
                self.failed_at = self.reads - 1
            raise RigError("io", "injected write failure")
        super().write(command)


def lockstep_config(**sections: dict) -> Any:
    data: dict[str, Any] = {"loop": {"mode": "lockstep"}, "controller": {"name": "pid"}}
    for k, v in sections.items():
        data[k] = {**data.get(k, {}), **v}
    return config_from_dict(data)


def make_service(rig_cls: type[SimRig] = SimRig, **sections: dict) -> Service:
    cfg = lockstep_config(**sections)
    svc = Service(cfg, rig_cls.from_config(cfg))
    svc.start()
    return svc


def wait_until(pred: Any, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def sample(svc: Service, seq: int) -> dict[str, Any]:
    """Telemetry sample `seq` (waits until it is written)."""
    assert wait_until(lambda: svc.telemetry.head > seq)
    cols, _ = svc.telemetry.read(seq, 1)
    assert cols["seq"] == [seq], f"sample {seq} already overwritten"
    return {f: cols[f][0] for f in cols}


def samples(svc: Service, lo: int, hi: int) -> dict[str, list]:
    assert wait_until(lambda: svc.telemetry.head >= hi)
    cols, _ = svc.telemetry.read(lo, hi - lo)
    assert cols["seq"] and cols["seq"][0] == lo, "samples already overwritten"
    return cols
