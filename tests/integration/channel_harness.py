"""A real Service on the real-time simulated rig with a real ChannelServer on loopback
ports chosen by the OS, for the channel tests (no mocks: real sockets, real loop)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from typing import Any

import pytest

from ehss_rt.channel.client import Client, Telemetry
from ehss_rt.channel.codec import encode


def make_config(channel: dict[str, Any] | None = None, **sections: Any) -> Any:
    from ehss_rt.config import config_from_dict

    ch = {"command_port": 0, "telemetry_port": 0, **(channel or {})}
    # Timing is not under test: a loaded machine missing periods must not latch a fault.
    loop = {"max_consecutive_overruns": 100000, **sections.pop("loop", {})}
    return config_from_dict({"channel": ch, "controller": {"name": "pid"}, "loop": loop,
                             **sections})


@contextlib.contextmanager
def running_service(channel: dict[str, Any] | None = None, **sections: Any) -> Iterator[Any]:
    try:
        from ehss_rt.channel.server import ChannelServer
        from ehss_rt.service import Service
    except ImportError as exc:
        pytest.skip(f"the service is not importable here: {exc}")
    cfg = make_config(channel, **sections)
    svc = Service(cfg)
    svc.start()
    srv = ChannelServer(svc, cfg.channel)
    try:
        srv.start()
        yield svc, srv
    finally:
        srv.stop()
        svc.stop()


def snapshot(svc: Any) -> dict[str, Any]:
    """What a rejected request must not change on the rig."""
    st = svc.status()
    return {"state": st["state"], "controller": st["controller"],
            "reference_mode": st["reference"]["mode"], "trajectory": st["trajectory"],
            "fault": st["fault"], "host_watchdog": st["host_watchdog"]["timeout_s"]}


def raw_request(c: Client, payload: bytes, timeout: float = 1.0) -> dict[str, Any] | None:
    c.send_raw(payload)
    return c.recv_reply(timeout)


def req(type: str, id: Any = 1, **fields: Any) -> bytes:
    return encode({"v": 1, "id": id, "type": type, **fields})


def wait_for(pred: Any, timeout: float = 3.0, step: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


def drain_telemetry(t: Telemetry, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t.recv(0.05)
