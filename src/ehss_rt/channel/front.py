"""The request front: the host link's request side in a process of its own.

The 1 kHz loop shares its interpreter's GIL with whatever else runs in the service
process. msgpack decode and pydantic validation of a hostile request are single C calls
that hold the GIL for up to hundreds of microseconds, and the loop thread that wakes
during one waits (measured by `ehss-rt bench fuzz`). So the ROUTER socket, the size limit,
decode, parse/validate, gains validation, the rate limit, the claim and every error
reply live here, in the SAME ChannelServer code as the in-process path; only requests
that passed validation reach the service, as small trusted msgpack frames over a
private ``ipc://`` PAIR socket (``ServiceProxy`` -> ``channel.frontlink.BackLink``).

Run as ``python -m ehss_rt.channel.front`` by ``FrontLink`` (never by hand): it reads one
JSON line on stdin (the channel config, the back endpoint, the counters to continue
from), binds, and reports ``ready`` (its endpoint) or ``failed`` (the error) on the back
link. It pings the service every PING_S with its counters; it exits when its parent dies,
on SIGTERM, or when the service stops answering.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from typing import Any

import msgpack
import zmq

from ehss_rt.channel.codec import encode
from ehss_rt.channel.config import ChannelConfig
from ehss_rt.channel.server import ChannelServer
from ehss_rt.errors import ServiceError

log = logging.getLogger("ehss_rt.channel.front")

PING_S = 0.05  # the front's pulse: counters to the service, and proof the thread runs
SERVICE_SILENT_S = 5.0  # no answer from the service this long: it is gone, exit


class ServiceGone(RuntimeError):
    """The service did not answer on the back link."""


class _Section:
    """Attribute reads of one config section, from its JSON form (``cfg.controller.x``)."""

    def __init__(self, data: dict[str, Any]) -> None:
        self._data = data

    def __getattr__(self, name: str) -> Any:
        try:
            v = self._data[name]
        except KeyError:
            raise AttributeError(name) from None
        return _Section(v) if isinstance(v, dict) else v


class _RemoteConfig(_Section):
    """`service.config` as ChannelServer uses it: its settings as the service had them
    when this front started (e.g. ``controller.measured_gain_bounds``), and `model_dump`
    (the `config` request) asked of the service, as it is now."""

    def __init__(self, proxy: ServiceProxy, data: dict[str, Any]) -> None:
        super().__init__(data)
        self._proxy = proxy

    def model_dump(self, mode: str = "json") -> dict[str, Any]:
        return dict(self._proxy.ask("config"))


class ServiceProxy:
    """What ChannelServer needs of the service (call, status, health, config), asked
    over the back link. One caller at a time: the front's command thread."""

    telemetry = None  # no loop phase to keep out of here: the loop is in another process

    def __init__(self, sock: zmq.Socket, config: dict[str, Any]) -> None:
        self.sock = sock
        self._n = 0
        self.config = _RemoteConfig(self, config)

    def ask(self, op: str, wait_s: float = 2.0, **fields: Any) -> Any:
        """Send {n, op, ...}; the reply's data, or the error it carries raised."""
        self._n += 1
        n = self._n
        self.sock.send(encode({"n": n, "op": op, **fields}))
        end = time.monotonic() + wait_s
        while True:
            left = end - time.monotonic()
            if left <= 0 or not self.sock.poll(int(left * 1000) + 1):
                raise ServiceGone(f"the service did not answer {op!r} within {wait_s} s")
            rep = msgpack.unpackb(self.sock.recv(), raw=False, strict_map_key=False)
            if rep.get("n") != n:
                continue  # the late answer to an earlier ask that timed out
            if "error" not in rep:
                return rep.get("data")
            err = rep["error"]
            if err["kind"] == "service":
                raise ServiceError(err["code"], err["message"])
            if err["kind"] == "timeout":
                raise TimeoutError(err["message"])
            raise RuntimeError(err["message"])

    def call(self, op: str, args: dict[str, Any] | None = None,
             timeout: float = 1.0) -> dict[str, Any]:
        try:
            return dict(self.ask("call", wait_s=timeout + 1.0, name=op, args=args,
                                 timeout=timeout) or {})
        except ServiceGone as exc:
            raise TimeoutError(str(exc)) from None

    def status(self) -> dict[str, Any]:
        return dict(self.ask("status"))

    def health(self) -> dict[str, Any]:
        return dict(self.ask("health"))


class FrontServer(ChannelServer):
    """ChannelServer's request side (role "front"), plus the pulse to the service."""

    def __init__(self, proxy: ServiceProxy, cfg: ChannelConfig, ctx: zmq.Context,
                 counters: dict[str, Any]) -> None:
        super().__init__(proxy, cfg, ctx, role="front")
        self.proxy = proxy
        self.counters.load(counters)
        self._parent = os.getppid()
        self._pinged = 0.0
        self._ready = False

    def _check_claim(self) -> None:  # called on every turn of the command thread
        super()._check_claim()
        if not self._ready:  # from this thread: it alone uses the back socket from now
            self._ready = True
            self.proxy.sock.send(encode({"n": 0, "op": "ready", "pid": os.getpid(),
                                         "endpoint": self.command_endpoint,
                                         "jit_loaded": "numba" in sys.modules,
                                         "snapshot": self.channel_health()}))
        now = time.monotonic()
        if now - self._pinged < PING_S:
            return
        self._pinged = now
        if os.getppid() != self._parent:
            log.warning("front: the service process is gone; exiting")
            self._running.clear()
            return
        try:
            self.proxy.ask("ping", wait_s=SERVICE_SILENT_S, snapshot=self.channel_health())
        except ServiceGone as exc:
            log.warning("front: %s; exiting", exc)
            self._running.clear()


def _pinned(cfg: ChannelConfig, endpoint: str | None) -> ChannelConfig:
    """`cfg` bound to `endpoint` (a restart takes the port its first run was given)."""
    if not endpoint:
        return cfg
    port = endpoint.rsplit(":", 1)[-1]
    if not port.isdigit():
        return cfg
    return cfg.model_copy(update={"command_port": int(port)})


NICE = 5  # the loop's process wins a contended core (a rig's loop has SCHED_FIFO anyway)


def main() -> int:
    os.nice(NICE)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="ehss-rt front: %(levelname)s %(message)s")
    init = json.loads(sys.stdin.readline())
    cfg = _pinned(ChannelConfig.model_validate(init["channel"]), init.get("endpoint"))
    ctx = zmq.Context()
    back = ctx.socket(zmq.PAIR)
    back.linger = 1000
    back.connect(init["back"])
    proxy = ServiceProxy(back, init.get("config") or {})
    srv = FrontServer(proxy, cfg, ctx, init.get("counters") or {})
    stop = False

    def on_signal(_signum: int, _frame: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the service decides (Ctrl-C hits both)
    try:
        srv.start()
    except (OSError, ValueError) as exc:
        back.send(encode({"n": 0, "op": "failed", "kind": type(exc).__name__,
                          "message": str(exc)}))
        back.close()
        return 3
    while not stop and srv.running:
        time.sleep(0.1)
    srv.stop()
    back.close()
    ctx.term()
    return 0


if __name__ == "__main__":
    sys.exit(main())
