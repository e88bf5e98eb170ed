"""The service side of the request front (channel/front.py): spawn it, answer its calls
on the back link, and treat its death or silence as the commander being lost.

The back thread decodes only small frames from our own front (validated there; bounded
here anyway), runs them as service calls and replies ``{n, data}`` or ``{n, error}``; no
pydantic, no client bytes. Like the in-process command thread, it does its Python work
outside the loop's quiet window (channel/phase.py).

A front that exits (its Popen is polled) or stays silent longer than
``heartbeat_timeout_s`` (it pings every 50 ms; a hung front is killed) is a lost
commander: if a claim was held, the loop's backup watchdog is cleared and the axis told
to hold, as when a commander goes silent. Then a new front is started on the same
endpoint, continuing the counters; `restarts` is reported in health.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import zmq

from ehss_rt.channel.codec import encode
from ehss_rt.channel.config import ChannelConfig
from ehss_rt.channel.guard import ExposureError
from ehss_rt.errors import ServiceError
from ehss_rt.procs import stop_process

log = logging.getLogger(__name__)

START_S = 30.0  # a front that has not bound within this is given up (imports on a loaded box)
RETRY_S = 1.0  # between attempts to restart a front that fails to start
# GIL time of an answer, measured (service.health(): p95 290 us, its loop.stats()
# percentiles; status/config/a call's hand-over: tens of us): an answer starts only
# with that much of the loop's free time ahead
HEALTH_S = 350e-6
CALL_S = 60e-6
# the front's start-up errors, raised here as the in-process server raises them
_ERRORS: dict[str, type[Exception]] = {"OSError": OSError, "ExposureError": ExposureError,
                                       "ValueError": ValueError}


class FrontLink:
    """One request front process and the back thread that serves it."""

    def __init__(self, service: Any, cfg: ChannelConfig, counters: Any, phase: Any,
                 channel_extra: Callable[[], dict[str, Any]], ctx: zmq.Context) -> None:
        self.service = service
        self.cfg = cfg
        self.counters = counters  # the service side's: request fields loaded from each ping
        self.phase = phase
        self.channel_extra = channel_extra  # what the service side adds to health's channel
        self.ctx = ctx
        self.snapshot: dict[str, Any] = {}  # the front's last channel_health()
        self.restarts = 0
        self.endpoint = ""
        self.pid: int | None = None
        self.jit_loaded = False  # the front process had numba in sys.modules when ready
        # a frame is one validated request's args, re-encoded: at most its own size, twice
        # over for floats that arrived as float32; anything larger is not from our front
        self.max_bytes = 2 * cfg.max_message_bytes + 65536
        self.hang_s = cfg.heartbeat_timeout_s
        self._dir = tempfile.mkdtemp(prefix="ehss-front-")  # mode 0700: ours alone
        self._spawned = 0
        self._proc: subprocess.Popen[str] | None = None
        self._sock: zmq.Socket | None = None
        self._claimed = False  # the front told the loop's watchdog a commander is there
        self._heard = 0.0
        self._running = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None

    # ----------------------------------------------------------------- lifecycle

    def start(self) -> str:
        """Spawn the front, wait until it has bound; its command endpoint. Raises the
        in-process server's errors (OSError for a bind, ValueError for keys)."""
        try:
            self._spawn(None)
        except BaseException:
            shutil.rmtree(self._dir, ignore_errors=True)
            raise
        self._running.set()
        self._thread = threading.Thread(target=self._serve, name="ehss-channel-back",
                                        daemon=True)
        self._thread.start()
        return self.endpoint

    def stop(self) -> None:
        self._stopping = True  # an exit from now on is no commander lost
        if self._proc is not None:  # the back thread still answers while it winds down
            stop_process(self._proc, timeout=5.0)
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._proc is not None and self._proc.poll() is None:  # restarted meanwhile
            stop_process(self._proc, timeout=5.0)
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None
        shutil.rmtree(self._dir, ignore_errors=True)

    def info(self) -> dict[str, Any]:
        alive = self._proc is not None and self._proc.poll() is None
        return {"pid": self.pid, "alive": alive, "restarts": self.restarts,
                "jit_loaded": self.jit_loaded}

    def _spawn(self, endpoint: str | None) -> None:
        self._spawned += 1
        addr = f"ipc://{self._dir}/back-{self._spawned}"
        sock = self.ctx.socket(zmq.PAIR)
        sock.linger = 0
        sock.bind(addr)
        # the front imports no control law (controllers.gains, not the registry), so no
        # numba: it starts in a fraction of a second; `info()["jit_loaded"]` says so
        proc = subprocess.Popen([sys.executable, "-m", "ehss_rt.channel.front"],
                                stdin=subprocess.PIPE, text=True)
        assert proc.stdin is not None
        cfg = getattr(self.service, "config", None)
        init = {"channel": self.cfg.model_dump(mode="json"), "back": addr,
                "endpoint": endpoint, "counters": self.counters.snapshot(),
                "config": cfg.model_dump(mode="json") if cfg is not None else {}}
        proc.stdin.write(json.dumps(init) + "\n")
        proc.stdin.close()
        proc.stdin = None  # written and closed: communicate() must not flush it
        try:
            msg = self._first_message(sock, proc)
        except BaseException:
            stop_process(proc, signal.SIGKILL, timeout=5.0)
            sock.close(linger=0)
            raise
        self._proc, self._sock = proc, sock
        self.pid, self.endpoint = int(msg["pid"]), str(msg["endpoint"])
        self.jit_loaded = bool(msg.get("jit_loaded"))
        self._load(msg["snapshot"])
        self._heard = time.monotonic()

    def _first_message(self, sock: zmq.Socket, proc: subprocess.Popen[str]) -> dict[str, Any]:
        end = time.monotonic() + START_S
        while time.monotonic() < end:
            if sock.poll(100):
                msg = self._decode(sock.recv())
                if msg.get("op") == "ready":
                    return msg
                if msg.get("op") == "failed":
                    raise _ERRORS.get(msg.get("kind", ""), OSError)(str(msg.get("message")))
            elif proc.poll() is not None:
                raise OSError(f"channel: the request front exited (status {proc.returncode}) "
                              "before it was ready; its error is on stderr above")
        raise OSError(f"channel: the request front did not start within {START_S:g} s")

    # ----------------------------------------------------------------- back thread

    def _serve(self) -> None:
        try:
            while self._running.is_set():
                sock, proc = self._sock, self._proc
                assert sock is not None and proc is not None
                if sock.poll(50):  # GIL released while waiting
                    raw = sock.recv()
                    self._wait_free(CALL_S)
                    self._answer(sock, raw)
                    self._heard = time.monotonic()
                elif self._stopping:
                    continue
                elif proc.poll() is not None:
                    self._lost(f"exited (status {proc.returncode})")
                elif time.monotonic() - self._heard > self.hang_s:
                    self._lost(f"silent for {self.hang_s:g} s")
        except Exception:  # never silently: the loop's backup watchdog still holds
            log.exception("channel: back thread failed")

    def _wait_free(self, need_s: float) -> None:
        """Start only with `need_s` of the loop's free time ahead (channel/phase.py)."""
        ph = self.phase
        if ph is None:
            return
        for _ in range(3):  # a few periods at most: a stalled loop must not stall us
            ph.wait_free()
            free = ph.free_for()
            if free >= need_s:
                return
            time.sleep(free)  # to the next quiet window; wait_free sleeps through it

    def _decode(self, raw: bytes) -> dict[str, Any]:
        if len(raw) > self.max_bytes:
            raise ValueError(f"back link frame of {len(raw)} bytes exceeds {self.max_bytes}")
        msg = msgpack.unpackb(raw, raw=False)
        if not isinstance(msg, dict):
            raise ValueError("back link frame is not a map")
        return msg

    def _answer(self, sock: zmq.Socket, raw: bytes) -> None:
        n = None
        try:
            msg = self._decode(raw)
            n, op = msg.get("n"), msg.get("op")
            if op == "ping":
                self._load(msg["snapshot"])
                data: Any = None
            elif op == "call":
                data = self._call(str(msg["name"]), msg.get("args"), float(msg["timeout"]))
            elif op == "status":
                data = self.service.status()
            elif op == "health":
                self._wait_free(HEALTH_S)
                data = {**self.service.health(), "channel": self.channel_extra()}
            elif op == "config":
                cfg = getattr(self.service, "config", None)
                data = cfg.model_dump(mode="json") if cfg is not None else {}
            else:
                raise ValueError(f"unknown back link op {op!r}")
            rep: dict[str, Any] = {"n": n, "data": data}
        except ServiceError as exc:
            rep = {"n": n, "error": {"kind": "service", "code": exc.code,
                                     "message": exc.message}}
        except TimeoutError as exc:
            rep = {"n": n, "error": {"kind": "timeout", "message": str(exc)}}
        except Exception as exc:
            log.exception("channel: back link")
            rep = {"n": n, "error": {"kind": "internal",
                                     "message": f"{type(exc).__name__}: {exc}"}}
        if n == 0:
            return  # ready/failed announcements are not answered
        with contextlib.suppress(zmq.ZMQError):
            sock.send(encode(rep), zmq.NOBLOCK)

    def _call(self, name: str, args: Any, timeout: float) -> Any:
        if name == "set_host_watchdog":  # the claim's two ends (ChannelServer._claim/_lose)
            self._claimed = isinstance(args, dict) and args.get("timeout_s") is not None
        return self.service.call(name, args, timeout=timeout)

    def _load(self, snapshot: dict[str, Any]) -> None:
        self.snapshot = snapshot
        self.counters.load(snapshot)

    def _lost(self, why: str) -> None:
        proc, sock = self._proc, self._sock
        assert proc is not None and sock is not None
        log.warning("channel: request front (pid %s) %s: commander lost; restarting it",
                    self.pid, why)
        stop_process(proc, signal.SIGKILL, timeout=5.0)  # a hung one is killed
        sock.close(linger=0)
        self._sock = None
        if self._claimed:  # as ChannelServer._check_claim does for a silent commander
            self._claimed = False
            self.counters.claims_lost += 1
            with contextlib.suppress(Exception):
                self.service.call("set_host_watchdog", {"timeout_s": None},
                                  timeout=self.cfg.request_timeout_s)
            with contextlib.suppress(Exception):
                self.service.call(self.cfg.on_commander_lost, None,
                                  timeout=self.cfg.request_timeout_s)
        self.snapshot = {**self.snapshot, "commander": None}
        self.restarts += 1
        while self._running.is_set() and not self._stopping:
            try:
                self._spawn(self.endpoint)
                log.warning("channel: request front restarted (pid %s) on %s", self.pid,
                            self.endpoint)
                return
            except Exception as exc:
                log.error("channel: request front restart failed: %s", exc)
                time.sleep(RETRY_S)
        self._running.clear()
