"""The host side of the link, usable as a library.

``Client`` talks to the command socket over DEALER: a lost reply times out and the next
request simply goes on (replies carry the request id, stale ones are discarded), so a
client never wedges. ``Telemetry`` subscribes to the PUB socket and counts every lost
sample from the sequence numbers.

    with Client("tcp://127.0.0.1:7410") as c:
        c.claim()                      # starts a heartbeat thread
        c.request("load_trajectory", spec={"name": "sim-multisine", "params": {}})
        c.request("activate"); c.request("start")
"""

from __future__ import annotations

import itertools
import threading
import time
from pathlib import Path
from typing import Any

import zmq
import zmq.auth

from ehss_rt.channel.codec import CodecError, decode, encode
from ehss_rt.channel.guard import check_secret_key
from ehss_rt.channel.messages import PROTOCOL_VERSION
from ehss_rt.errors import CodedError

DEFAULT_COMMAND = "tcp://127.0.0.1:7410"
DEFAULT_TELEMETRY = "tcp://127.0.0.1:7411"


class ChannelError(CodedError):
    """An error reply (or a timeout, code ``timeout``) from the service."""


def _curve(sock: zmq.Socket, server_key: str | Path | None, client_secret: str | Path | None
           ) -> None:
    """Make sock a CURVE client when keys are given (files from `ehss-host keygen`)."""
    if server_key is None and client_secret is None:
        return
    if server_key is None or client_secret is None:
        raise ValueError("CURVE needs both the server public key and the client secret key")
    check_secret_key(client_secret)  # a secret readable by others is refused
    server_pub, _ = zmq.auth.load_certificate(str(server_key))
    pub, sec = zmq.auth.load_certificate(str(client_secret))
    if sec is None:
        raise ValueError(f"{client_secret}: no secret key in this file")
    sock.curve_serverkey = server_pub
    sock.curve_publickey, sock.curve_secretkey = pub, sec


class Client:
    """Request/reply over DEALER. Thread-safe (one lock around each round trip)."""

    def __init__(self, endpoint: str = DEFAULT_COMMAND, *, timeout: float = 2.0,
                 name: str = "ehss-host", server_key: str | Path | None = None,
                 client_secret: str | Path | None = None,
                 context: zmq.Context | None = None) -> None:
        self.endpoint = endpoint
        self.timeout = timeout
        self.name = name
        self.ctx = context or zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.linger = 0
        _curve(self.sock, server_key, client_secret)
        self.sock.connect(endpoint)
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._hb_stop = threading.Event()
        self._hb_thread: threading.Thread | None = None
        self.heartbeat_timeout_s = 1.0
        self.claim_lost = False  # set by the heartbeat thread when the server says so
        self.stale_replies = 0

    # ----------------------------------------------------------------- raw

    def _send(self, frames: list[bytes], what: str, timeout: float) -> None:
        """A DEALER with no connection (e.g. its CURVE handshake refused) blocks a send
        forever, and POLLOUT can go true for a connection the handshake then drops: send
        without blocking until the deadline, else ChannelError timeout."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.sock.send_multipart(frames, flags=zmq.NOBLOCK)
                return
            except zmq.Again:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ChannelError("timeout", f"cannot send {what} to {self.endpoint}: "
                                       "no connection within the timeout (refused or not "
                                       "listening)") from None
                self.sock.poll(max(1, int(min(left, 0.05) * 1000)), zmq.POLLOUT)

    def send_raw(self, payload: bytes | list[bytes]) -> None:
        """Send bytes as they are (tests and tools); pair with recv_reply()."""
        with self._lock:
            self._send(payload if isinstance(payload, list) else [payload], "raw bytes",
                       self.timeout)

    def recv_reply(self, timeout: float | None = None) -> dict[str, Any] | None:
        """The next reply as a dict, or None after timeout. The service's unasked `probe`
        (sent to a commander after some connection closed) is no reply: skipped."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        with self._lock:
            while self.sock.poll(max(0, int(1000 * (deadline - time.monotonic())))):
                reply = decode(self.sock.recv())
                if not (isinstance(reply, dict) and reply.get("type") == "probe"
                        and reply.get("id") is None):
                    return reply
            return None

    def call(self, msg: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
        """Send one request map (id filled in) and return the whole reply map."""
        req_id = next(self._ids)
        msg = {"v": PROTOCOL_VERSION, **msg, "id": req_id}
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        with self._lock:
            self._send([encode(msg)], repr(msg.get("type")),
                       max(0.001, deadline - time.monotonic()))
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not self.sock.poll(max(1, int(left * 1000))):
                    raise ChannelError("timeout", f"no reply to {msg.get('type')!r} from "
                                       f"{self.endpoint} within the timeout")
                try:
                    reply = decode(self.sock.recv())
                except CodecError:
                    self.stale_replies += 1
                    continue
                if isinstance(reply, dict) and reply.get("id") == req_id:
                    return reply
                self.stale_replies += 1  # a reply to an earlier request that timed out

    # ----------------------------------------------------------------- typed

    def request(self, type: str, timeout: float | None = None, **fields: Any) -> dict[str, Any]:
        """One request; returns the reply's data or raises ChannelError."""
        reply = self.call({"type": type, **fields}, timeout)
        if reply.get("type") == "ok":
            return reply.get("data") or {}
        raise ChannelError(str(reply.get("code")), str(reply.get("message")))

    def hello(self) -> dict[str, Any]:
        return self.request("hello", client=self.name)

    def status(self) -> dict[str, Any]:
        return self.request("status")

    def health(self) -> dict[str, Any]:
        return self.request("health")

    def claim(self, heartbeat: bool = True) -> dict[str, Any]:
        """Take the claim; with heartbeat=True a thread keeps it alive until release()."""
        data = self.request("claim")
        self.heartbeat_timeout_s = float(data.get("heartbeat_timeout_s", 1.0))
        self.claim_lost = False
        if heartbeat and self._hb_thread is None:
            self._hb_stop.clear()
            self._hb_thread = threading.Thread(target=self._heartbeat, daemon=True,
                                               name="ehss-host-heartbeat")
            self._hb_thread.start()
        return data

    def release(self) -> dict[str, Any]:
        self.stop_heartbeat()
        return self.request("release")

    def stop_heartbeat(self) -> None:
        self._hb_stop.set()
        if self._hb_thread is not None:
            self._hb_thread.join(timeout=2.0)
            self._hb_thread = None

    def _heartbeat(self) -> None:
        period = self.heartbeat_timeout_s / 4.0
        while not self._hb_stop.wait(period):
            try:
                self.request("heartbeat", timeout=self.heartbeat_timeout_s / 2.0)
            except ChannelError as exc:
                if exc.code == "not_claimed":
                    self.claim_lost = True
                    return
            except zmq.ZMQError:
                return

    def close(self) -> None:
        self.stop_heartbeat()
        self.sock.close(linger=0)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Telemetry:
    """SUB socket for telemetry batches and health; counts lost samples by sequence."""

    def __init__(self, endpoint: str = DEFAULT_TELEMETRY, *, health: bool = True,
                 server_key: str | Path | None = None, client_secret: str | Path | None = None,
                 context: zmq.Context | None = None) -> None:
        self.ctx = context or zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.linger = 0
        self.sock.setsockopt(zmq.RCVHWM, 100_000)
        _curve(self.sock, server_key, client_secret)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"telemetry")
        if health:
            self.sock.setsockopt(zmq.SUBSCRIBE, b"health")
        self.sock.connect(endpoint)
        self.next_seq: int | None = None
        self.received = 0  # samples
        self.lost = 0  # samples missing between the first and the last received
        self.messages = 0
        self.last_health: dict[str, Any] | None = None

    def recv(self, timeout: float = 0.1) -> tuple[str, dict[str, Any]] | None:
        """One message ('telemetry' or 'health', body) or None after timeout."""
        if not self.sock.poll(int(timeout * 1000)):
            return None
        topic, payload = self.sock.recv_multipart()
        msg = decode(payload)
        if topic == b"telemetry":
            self._count(msg)
            return "telemetry", msg
        self.last_health = msg
        return topic.decode(errors="replace"), msg

    def _count(self, msg: dict[str, Any]) -> None:
        seq0, n = int(msg["seq0"]), int(msg["n"])
        if self.next_seq is not None and seq0 > self.next_seq:
            self.lost += seq0 - self.next_seq
        self.next_seq = seq0 + n
        self.received += n
        self.messages += 1

    def wait_connected(self, timeout: float = 2.0) -> bool:
        """Block until the first telemetry batch arrives (PUB/SUB slow joiner)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.recv(0.05)
            if got is not None and got[0] == "telemetry":
                return True
        return False

    def close(self) -> None:
        self.sock.close(linger=0)

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
