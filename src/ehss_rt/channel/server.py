"""The service side of the host link: a ROUTER socket for requests and a PUB socket for
telemetry, each on its own thread (never the loop thread).

Every request gets exactly one reply: ``ok`` with data, or ``error`` with a code and a
message. One client at a time holds the claim and may command; the others may only read.
The axis never tracks on its own: a commander that stays silent for
``heartbeat_timeout_s`` or closes its connection loses the claim, and one that releases
it while a trajectory or stream runs ends that motion; the axis then holds the measured
position, or is deactivated (``[channel] on_commander_lost``), as a real rig must when
its host PC dies. Validation happens here, before a request reaches the service, so a
bad request changes nothing on the rig.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import select
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, cast

import zmq
import zmq.auth
from pydantic import ValidationError
from zmq.utils.monitor import recv_monitor_message

from ehss_rt import __version__
from ehss_rt.channel import messages as m
from ehss_rt.channel.codec import CodecError, decode, encode
from ehss_rt.channel.config import ChannelConfig
from ehss_rt.channel.guard import check_exposure
from ehss_rt.commands import OPS
from ehss_rt.controllers import gains_model
from ehss_rt.controllers.bounds import out_of_bounds
from ehss_rt.errors import ServiceError, first_error
from ehss_rt.telemetry import CONTROLLER_NAMES, FAULT_CODES, STATE_NAMES, TelemetryRing

log = logging.getLogger(__name__)

# Requests that go to the service as service.call(op, args) when the claim is held:
# the command table's ops marked `claimed` (ehss_rt.commands, the one list of ops).
SERVICE_OPS = frozenset(name for name, op in OPS.items() if op.claimed)
CLIENT_TTL_S = 10.0  # a client not heard from for this long is no longer counted
MAX_TRACKED_CLIENTS = 256
# Laws the host link does not offer an operator: `sysid` is the identification
# excitation (a wide-band valve signal, not a tracking law); `ehss-rt identify` runs it
# on its own guarded path (ehss_rt.ident.experiment), never through this link.
HOST_REFUSED_LAWS = frozenset({"sysid"})
# After a connection closes, probe the commander this often for this long: the ROUTER
# drops a closed peer's pipe a moment after the monitor reports the close.
PROBE_EVERY_S = 0.02
PROBE_FOR_S = 0.3
PROBE = encode({"v": m.PROTOCOL_VERSION, "id": None, "type": "probe"})


class _Counters:
    """Plain ints, written by one thread each; reads under the GIL are consistent enough."""

    def __init__(self) -> None:
        self.requests = 0
        self.ok = 0
        self.rejected: Counter[str] = Counter()
        self.disconnects = 0  # includes peers dropped for an oversized message
        self.auth_failures = 0
        self.claims = 0
        self.claims_lost = 0
        self.telemetry_messages = 0
        self.telemetry_samples = 0
        self.server_dropped = 0  # samples overwritten in the ring before we read them
        self.health_messages = 0

    def snapshot(self) -> dict[str, Any]:
        rej = dict(self.rejected)
        return {
            "requests": self.requests, "ok": self.ok,
            "rejected": sum(rej.values()), "rejected_by_code": rej,
            "disconnects": self.disconnects, "auth_failures": self.auth_failures,
            "claims": self.claims, "claims_lost": self.claims_lost,
            "telemetry_messages": self.telemetry_messages,
            "telemetry_samples": self.telemetry_samples,
            "telemetry_server_dropped": self.server_dropped,
            "health_messages": self.health_messages,
        }


class ChannelServer:
    """Host link for one Service. ``start()`` binds (raising on failure) and starts the
    command and telemetry threads; ``stop()`` joins them and closes the sockets."""

    def __init__(self, service: Any, config: ChannelConfig, context: zmq.Context | None = None):
        self.service = service
        self.cfg = config
        self.ctx = context or zmq.Context.instance()
        self.counters = _Counters()
        self._running = threading.Event()
        self._threads: list[threading.Thread] = []
        self._auth: Any = None
        self._commander: bytes | None = None
        self._commander_seen = 0.0
        self._probe_until = 0.0  # probing the commander after a connection closed
        self._probe_next = 0.0
        self.left: list[dict[str, Any]] = []  # the last leave reactions (why, did, t)
        self._watchdog_fed = 0.0
        self._clients: dict[bytes, tuple[float, str]] = {}
        self._t0 = time.monotonic()
        self._router: zmq.Socket | None = None
        self._pub: zmq.Socket | None = None
        self.command_endpoint = ""
        self.telemetry_endpoint = ""
        self.last_published_seq = -1
        self._phase = _loop_phase(service)
        self.insecure: str | None = None  # the warning of an allowed insecure bind
        # Per-request stage times (perf_counter, one clock for every process on the
        # machine), kept only when asked for (trace_stages): where a round trip goes.
        self.stages: collections.deque[dict[str, Any]] | None = None
        self._st: dict[str, Any] | None = None  # the request being handled, traced
        self._quiet_waited = 0.0  # [s] the command thread slept through a quiet window

    def trace_stages(self, keep: int = 100_000) -> None:
        """Keep the stage times of the last `keep` requests in `stages`: received (off
        the socket), parsed (decoded and validated), queued and applied (by the loop, ops
        it applies), answered (back on this thread) and sent (encoded, handed to the
        socket); with the request's id, type, client name, the loop's deadline at
        receipt and how long this thread had just slept through the loop's quiet window
        (`quiet_wait` [s])."""
        self.stages = collections.deque(maxlen=keep)

    # ----------------------------------------------------------------- lifecycle

    def _secure(self, sock: zmq.Socket) -> None:
        if not self.cfg.curve:
            return
        pub, sec = zmq.auth.load_certificate(self.cfg.curve_server_secret)
        if sec is None:
            raise ValueError(f"channel.curve_server_secret: {self.cfg.curve_server_secret} "
                             "holds no secret key")
        sock.curve_publickey, sock.curve_secretkey = pub, sec
        sock.curve_server = True

    def start(self) -> None:
        self.insecure = check_exposure(self.cfg)  # raises ExposureError (a ValueError)
        if self.cfg.curve:
            from zmq.auth.thread import ThreadAuthenticator

            allow = Path(self.cfg.curve_allow_dir)
            if not allow.is_dir():
                raise ValueError(f"channel.curve_allow_dir: {allow} is not a directory")
            self._auth = ThreadAuthenticator(self.ctx, log=logging.getLogger("ehss_rt.auth"))
            self._auth.start()
            self._auth.configure_curve(domain="*", location=str(allow))
        router = pub = None
        try:
            router = self.ctx.socket(zmq.ROUTER)
            router.linger = 0
            router.setsockopt(zmq.MAXMSGSIZE, self.cfg.max_message_bytes)
            router.setsockopt(zmq.SNDHWM, 1000)
            # a send to a peer that is gone raises EHOSTUNREACH: how a closed
            # commander's connection is told apart from the others' (_probe)
            router.setsockopt(zmq.ROUTER_MANDATORY, 1)
            self._secure(router)
            router.bind(self.cfg.command_endpoint)
            pub = self.ctx.socket(zmq.PUB)
            pub.linger = 0
            pub.setsockopt(zmq.SNDHWM, self.cfg.pub_hwm)
            pub.setsockopt(zmq.MAXMSGSIZE, 4096)  # subscribers only send subscriptions
            self._secure(pub)
            pub.bind(self.cfg.telemetry_endpoint)
        except (zmq.ZMQError, OSError, ValueError) as exc:
            for sock in (router, pub):
                if sock is not None:
                    sock.close()
            self._stop_auth()
            if not isinstance(exc, zmq.ZMQError):
                raise
            raise OSError(f"channel: cannot bind {self.cfg.command_endpoint} / "
                          f"{self.cfg.telemetry_endpoint}: {exc}") from None
        self.command_endpoint = router.getsockopt_string(zmq.LAST_ENDPOINT)
        self.telemetry_endpoint = pub.getsockopt_string(zmq.LAST_ENDPOINT)
        self._router, self._pub = router, pub
        self._running.set()
        for target, name in ((self._command_thread, "ehss-channel-cmd"),
                             (self._telemetry_thread, "ehss-channel-tlm")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info("channel: commands on %s, telemetry on %s%s", self.command_endpoint,
                 self.telemetry_endpoint, " (CURVE)" if self.cfg.curve else "")

    @property
    def running(self) -> bool:
        """True while started and every thread of this server still runs."""
        return self._running.is_set() and all(t.is_alive() for t in self._threads)

    def _stop_auth(self) -> None:
        if self._auth is not None:
            with contextlib.suppress(Exception):
                self._auth.stop()
            self._auth = None

    def stop(self) -> None:
        self._running.clear()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._stop_auth()

    def __enter__(self) -> ChannelServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ----------------------------------------------------------------- commands

    def _command_thread(self) -> None:
        router = self._router
        assert router is not None
        monitor = router.get_monitor_socket(
            zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
            | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
        )
        rate = self.cfg.max_requests_per_s
        burst = max(1.0, rate * 0.01)  # 10 ms worth of requests at most in one go
        tokens, last = burst, time.monotonic()
        phase = self._phase
        # The socket's FD (edge-triggered: check EVENTS after each wake) lets us wait with
        # sub-millisecond timeouts, so the wait can end before the loop's quiet window.
        fd = cast(int, router.getsockopt(zmq.FD))  # pyzmq types options as int | bytes
        try:
            while self._running.is_set():
                now = time.monotonic()
                tokens = min(burst, tokens + (now - last) * rate)
                last = now
                if tokens < 1.0:
                    # Over budget: leave requests queued in the socket (the sender feels
                    # back-pressure; ROUTER fair-queues, so other clients still get turns).
                    self._sleep((1.0 - tokens) / rate)
                    self._check_claim()
                    continue
                w0 = time.perf_counter()
                if phase is not None:
                    phase.wait_free()  # never runnable around the loop's deadline
                self._quiet_waited = time.perf_counter() - w0
                if cast(int, router.getsockopt(zmq.EVENTS)) & zmq.POLLIN:
                    for _ in range(min(20, int(tokens))):  # short bursts: the GIL goes back
                        if phase is not None and phase.free_for() < 60e-6:
                            break
                        try:
                            frames = router.recv_multipart(zmq.NOBLOCK, copy=True)
                        except zmq.Again:
                            break
                        tokens -= 1.0
                        self._on_frames(router, frames)
                        self._quiet_waited = 0.0  # only the burst's first waited
                else:
                    wait = 0.05 if phase is None else max(0.0, phase.free_for() - 50e-6)
                    # wake for the commander's heartbeat deadline too: a lost claim holds
                    # the axis on time, not up to 50 ms late (lock-step has no phase)
                    select.select([fd], [], [], min(0.05, wait, self._claim_due_in()))
                if monitor.poll(0):
                    self._on_monitor(monitor)
                self._probe(router)
                self._check_claim()
        except Exception:  # never let the thread die silently; the loop keeps running
            log.exception("channel: command thread failed")
        finally:
            with contextlib.suppress(Exception):
                router.disable_monitor()
            monitor.close(linger=0)
            router.close(linger=0)
            self._router = None

    def _sleep(self, seconds: float) -> None:
        if self._phase is not None:
            self._phase.sleep(seconds)
        else:
            time.sleep(seconds)

    def _on_monitor(self, monitor: zmq.Socket) -> None:
        while True:
            try:
                ev = recv_monitor_message(monitor, zmq.NOBLOCK)
            except zmq.Again:
                return
            if ev["event"] == zmq.EVENT_DISCONNECTED:
                self.counters.disconnects += 1
                if self._commander is not None:  # whose? _probe finds out
                    self._probe_until = time.monotonic() + PROBE_FOR_S
                    self._probe_next = 0.0
            elif ev["event"] == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                self.counters.auth_failures += 1
                self.counters.rejected["auth"] += 1
            elif ev["event"] == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
                self.counters.rejected["handshake"] += 1

    def _probe(self, router: zmq.Socket) -> None:
        """After a connection closed: is the commander's among them? A message to it
        (`probe`, id nil: a client discards it as it does any reply it does not wait
        for) raises EHOSTUNREACH once its pipe is gone."""
        now = time.monotonic()
        if self._commander is None or now > self._probe_until or now < self._probe_next:
            return
        self._probe_next = now + PROBE_EVERY_S
        try:
            router.send_multipart([self._commander, PROBE], zmq.NOBLOCK)
        except zmq.ZMQError as exc:
            if exc.errno == zmq.EHOSTUNREACH:
                log.warning("channel: the commander's connection closed: claim lost")
                self.counters.claims_lost += 1
                self._probe_until = 0.0
                self._lose_claim("disconnect")

    def _on_frames(self, router: zmq.Socket, frames: list[bytes]) -> None:
        ident = frames[0]
        self.counters.requests += 1
        if self.stages is not None:
            self._st = {"recv": time.perf_counter(), "deadline": self._deadline(),
                        "quiet_wait": self._quiet_waited}
        # A REQ client puts an empty delimiter frame before the message; answer in kind.
        head = [ident, b""] if len(frames) == 3 and frames[1] == b"" else [ident]
        try:
            if len(frames) != len(head) + 1:
                raise m.MessageError(
                    "bad_envelope", f"expected one frame per message, got {len(frames) - 1}"
                )
            reply = self._handle(ident, frames[-1])
            self.counters.ok += 1
        except m.MessageError as exc:
            self.counters.rejected[exc.code] += 1
            reply = m.error_reply(exc.req_id, exc.re, exc.code, exc.message)
        except Exception as exc:  # a server bug must still produce one reply
            log.exception("channel: internal error")
            self.counters.rejected["internal"] += 1
            reply = m.error_reply(None, None, "internal", f"{type(exc).__name__}: {exc}")
        st = self._st
        if st is not None:
            st["answered"] = time.perf_counter()
        out = encode(reply)
        if st is not None:
            st["sent"] = time.perf_counter()  # before the send: the client may have it first
        # Peer gone or its queue full: it times out on its side; we never wedge.
        with contextlib.suppress(zmq.ZMQError):
            router.send_multipart([*head, out], zmq.NOBLOCK)
        if st is not None and self.stages is not None and "id" in st:
            st["client"] = self._clients.get(ident, (0.0, ""))[1]
            self.stages.append(st)
        self._st = None

    def _deadline(self) -> float:
        loop = getattr(self.service, "loop", None)
        return float(getattr(loop, "deadline", float("nan")))

    def _handle(self, ident: bytes, payload: bytes) -> dict[str, Any]:
        try:
            obj = decode(payload, self.cfg.max_message_bytes)
        except CodecError as exc:
            raise m.MessageError("bad_msgpack", str(exc)) from None
        req = m.parse_request(obj)
        if self._st is not None:
            self._st.update(parsed=time.perf_counter(), id=req.id, type=req.type)
        now = time.monotonic()
        self._touch_client(ident, now, getattr(req, "client", None))
        if ident == self._commander:
            self._commander_seen = now  # any message from the commander keeps the claim
        try:
            data = self._dispatch(ident, req)
        except m.MessageError as exc:
            exc.req_id, exc.re = req.id, req.type
            raise
        return m.ok_reply(req.id, req.type, data)

    def _touch_client(self, ident: bytes, now: float, name: str | None) -> None:
        old = self._clients.get(ident)
        self._clients[ident] = (now, name if name is not None else (old[1] if old else ""))
        if len(self._clients) > MAX_TRACKED_CLIENTS:
            oldest = min(self._clients, key=lambda k: self._clients[k][0])
            del self._clients[oldest]

    def _dispatch(self, ident: bytes, req: m._Request) -> dict[str, Any]:
        t = req.type
        if t == "hello":
            return self._hello(ident)
        if t == "status":
            st = dict(self.service.status())
            st["channel"] = self._claim_info(ident)
            return st
        if t == "health":
            return self.health()
        if t == "config":
            cfg = getattr(self.service, "config", None)
            return cfg.model_dump(mode="json") if cfg is not None else {}
        if t == "claim":
            return self._claim(ident)
        if t == "release":
            self._require_claim(ident)
            return {"released": True, "left": self._lose_claim("release")}
        if t == "heartbeat":
            # Answered here, no period waited for: the claim is this server's (kept by
            # any message from the commander, _handle), and the loop's backup watchdog
            # is fed by this thread while the claim is valid (_check_claim).
            self._require_claim(ident)
            return {"claimed": True, "heartbeat_timeout_s": self.cfg.heartbeat_timeout_s}
        if t in SERVICE_OPS:
            self._require_claim(ident)
            args = m.request_args(req)
            self._refuse_host_laws(t, args)
            if t == "set_gains":
                args["gains"] = self._validated_gains(args["controller"], args["gains"])
            return self._service(t, args or None)
        raise m.MessageError("unknown_type", f"unknown request type {t!r}")

    # ----------------------------------------------------------------- the claim

    def _claim_info(self, ident: bytes) -> dict[str, Any]:
        return {"claimed": self._commander is not None, "you_hold_claim": ident == self._commander,
                "heartbeat_timeout_s": self.cfg.heartbeat_timeout_s}

    def _claim(self, ident: bytes) -> dict[str, Any]:
        if self._commander is not None and self._commander != ident:
            name = self._clients.get(self._commander, (0.0, ""))[1] or "another client"
            raise m.MessageError("claimed_by_other", f"the claim is held by {name}; "
                                 "commands from you are refused until it is released or lost")
        if self._commander is None:
            self.counters.claims += 1
        self._commander = ident
        self._commander_seen = time.monotonic()
        # Backup watchdog in the loop itself: if this thread dies, the loop still holds.
        with contextlib.suppress(Exception):
            self.service.call("set_host_watchdog",
                              {"timeout_s": 2.0 * self.cfg.heartbeat_timeout_s},
                              timeout=self.cfg.request_timeout_s)
        return {"claimed": True, "heartbeat_timeout_s": self.cfg.heartbeat_timeout_s}

    def _require_claim(self, ident: bytes) -> None:
        if self._commander != ident:
            who = "another client" if self._commander is not None else "nobody"
            raise m.MessageError("not_claimed", f"this client does not hold the claim "
                                 f"({who} does); send 'claim' first")

    def _lose_claim(self, why: str) -> str | None:
        self._commander = None
        with contextlib.suppress(Exception):
            self.service.call("set_host_watchdog", {"timeout_s": None},
                              timeout=self.cfg.request_timeout_s)
        return self._leave(why)

    def _leave(self, why: str) -> str | None:
        """The service's side of a commander leaving (`why`: release, silent,
        disconnect): an active axis is made safe by `[channel] on_commander_lost`,
        hold (closed loop at the measured position) or deactivate (valve null). A
        release leaves a holding axis as it is and ends only a running motion. Returns
        what was done (None: nothing needed)."""
        try:
            st = self.service.status()
        except Exception:  # no answer: the loop's own host watchdog covers it
            st = {"state": "active", "reference": {"mode": "?"}}
        if str(st.get("state")) != "active":
            return None  # any other state is already safe
        moving = (st.get("reference") or {}).get("mode") != "hold"
        if why == "release" and not moving:
            return None
        did = self.cfg.on_commander_lost
        with contextlib.suppress(Exception):
            self.service.call(did, None, timeout=self.cfg.request_timeout_s)
        log.warning("channel: commander %s%s: axis %s", why,
                    " during a motion" if moving else "",
                    "holding" if did == "hold" else "deactivated")
        self.left = [*self.left[-9:], {"why": why, "did": did, "moving": moving,
                                       "uptime_s": round(time.monotonic() - self._t0, 3)}]
        return did

    def _claim_due_in(self) -> float:
        """Seconds until a silent commander loses the claim (0.05 when nobody holds it)."""
        if self._commander is None:
            return 0.05
        due = self._commander_seen + self.cfg.heartbeat_timeout_s - time.monotonic()
        return max(0.0, due) + 1e-4

    def _check_claim(self) -> None:
        if self._commander is None:
            return
        now = time.monotonic()
        if now - self._commander_seen > self.cfg.heartbeat_timeout_s:
            log.warning("channel: commander silent for %.2f s: claim lost, holding",
                        self.cfg.heartbeat_timeout_s)
            self.counters.claims_lost += 1
            self._lose_claim("silent")
        elif now - self._watchdog_fed > self.cfg.heartbeat_timeout_s / 4.0:
            # Feed the loop's backup watchdog while the claim is valid: it then trips only
            # if this thread stops (the claim itself is kept by any commander message).
            # Posted, not waited for: a request arriving meanwhile is not held up to a
            # period behind it.
            self._watchdog_fed = now
            with contextlib.suppress(Exception):
                self.service.post("heartbeat")

    # ----------------------------------------------------------------- helpers

    def _refuse_host_laws(self, op: str, args: dict[str, Any]) -> None:
        """`sysid` is no operator's controller (HOST_REFUSED_LAWS): not selectable, no
        gains, and an axis configured with it is not activated from here."""
        name = args.get("name") if op == "select_controller" else (
            args.get("controller") if op == "set_gains" else None)  # fmt: skip
        if op == "activate":
            with contextlib.suppress(Exception):
                name = self.service.status().get("controller")
        if name in HOST_REFUSED_LAWS:
            offered = [c for c in CONTROLLER_NAMES if c not in HOST_REFUSED_LAWS | {"hold"}]
            raise m.MessageError(
                "unknown_controller",
                f"{op}: {name!r} is the identification excitation, not an operator's "
                f"controller; it runs only through `ehss-rt identify`. Controllers: "
                f"{', '.join(offered)}")

    def _validated_gains(self, controller: str, gains: dict[str, float]) -> dict[str, float]:
        try:
            model = gains_model(controller)
        except ValueError as exc:
            raise m.MessageError("unknown_controller", str(exc)) from None
        unknown = sorted(set(gains) - set(model.model_fields))
        if unknown:
            raise m.MessageError("gains_out_of_bounds", f"{controller} has no gain(s) "
                                 f"{unknown}; known: {sorted(model.model_fields)}")
        try:
            checked = model.model_validate(gains).model_dump()
        except ValidationError as exc:
            key, msg = first_error(exc)
            raise m.MessageError("gains_out_of_bounds",
                                 f"{controller} gain {key!r}: {msg}") from None
        cfg = getattr(self.service, "config", None)
        why = out_of_bounds(controller, gains) if (
            cfg is None or cfg.controller.measured_gain_bounds) else ""  # fmt: skip
        if why:
            raise m.MessageError("gains_out_of_bounds", f"{controller} gain {why}")
        return {k: checked[k] for k in gains}  # only what the host sent: no silent resets

    def _service(self, op: str, args: dict[str, Any] | None) -> dict[str, Any]:
        try:
            data = self.service.call(op, args, timeout=self.cfg.request_timeout_s,
                                     stamps=self._st)
        except ServiceError as exc:
            raise m.MessageError(exc.code, exc.message) from None
        except TimeoutError:
            raise m.MessageError("timeout", f"the loop did not take {op!r} within "
                                 f"{self.cfg.request_timeout_s} s") from None
        return dict(data or {})

    def _hello(self, ident: bytes) -> dict[str, Any]:
        info: dict[str, Any] = {
            "server": "ehss-rt", "version": __version__, "protocol": m.PROTOCOL_VERSION,
            "telemetry_fields": list(TelemetryRing.FIELDS),
            "telemetry_period_s": self.cfg.telemetry_period_s,
            "heartbeat_timeout_s": self.cfg.heartbeat_timeout_s,
            "on_commander_lost": self.cfg.on_commander_lost,
            **_loop_limits(getattr(self.service, "config", None)),
            "max_message_bytes": self.cfg.max_message_bytes,
            "curve": self.cfg.curve,
            "insecure_network": self.insecure,
            "requests": sorted(m.REQUEST_MODELS),
        }
        info.update(_telemetry_tables())
        info["channel"] = self._claim_info(ident)
        return info

    # ----------------------------------------------------------------- telemetry

    def health(self) -> dict[str, Any]:
        try:
            svc = dict(self.service.health())
        except Exception as exc:  # health must never take the channel down
            svc = {"error": f"{type(exc).__name__}: {exc}"}
        svc["channel"] = self.channel_health()
        return svc

    def channel_health(self) -> dict[str, Any]:
        """health's `channel`: the counters, clients and claim."""
        now = time.monotonic()
        clients = [v for v in self._clients.values() if now - v[0] < CLIENT_TTL_S]
        commander = self._clients.get(self._commander, (0.0, "?"))[1] if self._commander else None
        return {**self.counters.snapshot(), "clients": len(clients),
                "commander": commander, "last_leave": self.left[-1] if self.left else None,
                "uptime_s": round(now - self._t0, 3),
                "insecure_network": self.insecure}

    def _telemetry_thread(self) -> None:
        pub = self._pub
        assert pub is not None
        ring = self.service.telemetry
        period = self.cfg.telemetry_period_s
        nxt = ring.head  # publish from now on; history is not replayed
        next_tick = time.monotonic() + period
        next_health = time.monotonic() + self.cfg.health_period_s
        try:
            while self._running.is_set():
                delay = next_tick - time.monotonic()
                if delay > 0:
                    self._sleep(delay)
                next_tick += period
                if next_tick < time.monotonic():  # fell behind: re-phase, no burst
                    next_tick = time.monotonic() + period
                if self._phase is not None:
                    self._phase.wait_free()
                nxt = self._publish_batches(pub, ring, nxt)
                if time.monotonic() >= next_health:
                    next_health += self.cfg.health_period_s
                    self._publish(pub, b"health", m.health_message(time.time(), self.health()))
                    self.counters.health_messages += 1
        except Exception:
            log.exception("channel: telemetry thread failed")
        finally:
            pub.close(linger=0)
            self._pub = None

    def _publish_batches(self, pub: zmq.Socket, ring: Any, nxt: int) -> int:
        for _ in range(1000):  # bounded: at most 1000 messages per tick
            cols, new = ring.read(nxt, self.cfg.telemetry_batch_max)
            seqs = cols.get("seq") or []
            if not seqs:
                return new
            if seqs[0] != nxt:
                self.counters.server_dropped += max(0, seqs[0] - nxt)
            self._publish(pub, b"telemetry", m.telemetry_batch(cols))
            self.counters.telemetry_messages += 1
            self.counters.telemetry_samples += len(seqs)
            self.last_published_seq = seqs[-1]
            nxt = new
        return nxt

    @staticmethod
    def _publish(pub: zmq.Socket, topic: bytes, msg: dict[str, Any]) -> None:
        with contextlib.suppress(zmq.Again):
            pub.send_multipart([topic, encode(msg)], zmq.NOBLOCK)


def _loop_phase(service: Any) -> Any:
    """A LoopPhase for a real-time loop (None in lock-step: its time is not wall time)."""
    from ehss_rt.channel.phase import LoopPhase

    loop = getattr(getattr(service, "config", None), "loop", None)
    if loop is None or getattr(loop, "mode", "realtime") != "realtime":
        return None
    running = getattr(service, "loop", None)  # FixedRateLoop: it publishes its deadline
    if running is None or not hasattr(running, "deadline"):
        return None
    return LoopPhase(running, float(loop.period), float(loop.spin_us) * 1e-6)


def _loop_limits(cfg: Any) -> dict[str, Any]:
    """hello's loop rate and axis limits, from the service's config; empty when the
    service has none."""
    if cfg is None:
        return {}
    lp, sc = cfg.loop, cfg.supervisor
    return {"rate_hz": float(lp.rate_hz), "period_s": 1.0 / float(lp.rate_hz),
            "limits": {k: float(getattr(sc, k)) for k in LIMIT_KEYS}}


LIMIT_KEYS = ("stroke_min", "stroke_max", "velocity_max", "accel_max", "start_tolerance_m",
              "u_max")


def _telemetry_tables() -> dict[str, Any]:
    """The small-int tables of telemetry (state, fault, controller), for `hello`."""
    return {"state_names": list(STATE_NAMES), "fault_codes": list(FAULT_CODES),
            "controller_names": list(CONTROLLER_NAMES)}
