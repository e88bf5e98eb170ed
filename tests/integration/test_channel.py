"""The host link with real sockets against a real service on the real-time simulated rig:
round trips, telemetry without loss, the single-commander claim, heartbeat loss -> hold,
and every kind of malformed input rejected, counted and harmless."""

from __future__ import annotations

import math
import time
from typing import Any

import msgpack
import pytest
import zmq
from channel_harness import drain_telemetry, raw_request, req, running_service, snapshot, wait_for

from ehss_rt.channel.client import ChannelError, Client, Telemetry
from ehss_rt.channel.codec import encode

HEARTBEAT_S = 2.0


@pytest.fixture(scope="module")
def link() -> Any:
    # heartbeat_timeout_s 2 s: at 0.4 s a commander's heartbeat thread (every 0.1 s) lost
    # its claim at load ~12 in the middle of a malformed-input case (not_claimed); the
    # claim's loss itself is tested with this timeout
    with running_service({"max_message_bytes": 65536,
                          "heartbeat_timeout_s": HEARTBEAT_S}) as pair:
        yield pair


@pytest.mark.slow
def test_hello_status_health_and_lossless_telemetry(link: Any) -> None:
    svc, srv = link
    with Client(srv.command_endpoint) as c, Telemetry(srv.telemetry_endpoint) as tlm:
        hello = c.hello()
        assert hello["protocol"] == 1 and "x" in hello["telemetry_fields"]
        assert hello["state_names"][1] == "inactive"
        assert c.status()["state"] == "inactive"
        assert "channel" in c.health() and "loop" in c.health()
        assert tlm.wait_connected(2.0)
        h0 = svc.telemetry.head
        drain_telemetry(tlm, 1.0)
        made = svc.telemetry.head - h0  # < 1000 when a loaded machine skips periods
        assert tlm.received >= made - 100  # all but the last batches still in flight
        assert tlm.lost == 0
        # a health message arrives on the same socket at 1 Hz
        assert wait_for(lambda: tlm.recv(0.05) is not None and tlm.last_health is not None, 2.5)
        assert tlm.last_health["type"] == "health"


def test_replies_are_what_the_protocol_says(link: Any) -> None:
    """The bytes a real server sends: an ok reply and an error reply, key for key."""
    _, srv = link
    with Client(srv.command_endpoint) as c:
        ok = raw_request(c, req("status", id=7))
        err = raw_request(c, b"\xc1")  # 0xc1 is never valid msgpack
        bad = raw_request(c, req("select_controller", id="q"))  # name missing
    assert ok is not None and err is not None and bad is not None
    assert set(ok) == {"v", "id", "type", "re", "data"}
    assert (ok["v"], ok["id"], ok["type"], ok["re"]) == (1, 7, "ok", "status")
    assert ok["data"]["state"] in ("inactive", "active")
    assert set(err) == {"v", "id", "type", "re", "code", "message"}
    assert (err["id"], err["type"], err["re"], err["code"]) == (None, "error", None, "bad_msgpack")
    assert (bad["id"], bad["re"], bad["code"]) == ("q", "select_controller", "invalid_field")
    assert "name" in bad["message"]


def test_single_commander_claim(link: Any) -> None:
    svc, srv = link
    with Client(srv.command_endpoint, name="a") as a, Client(srv.command_endpoint, name="b") as b:
        a.hello()
        b.hello()
        a.claim()
        try:
            with pytest.raises(ChannelError) as info:
                b.claim()
            assert info.value.code == "claimed_by_other" and "a" in info.value.message
            before = snapshot(svc)
            with pytest.raises(ChannelError) as info:
                b.request("select_controller", name="dsc")
            assert info.value.code == "not_claimed"
            assert snapshot(svc) == before
            assert b.status()["channel"]["claimed"] is True  # others may read
            assert a.request("select_controller", name="dsc")["controller"] == "dsc"
        finally:
            a.release()
        b.claim()
        assert b.request("select_controller", name="pid")["controller"] == "pid"
        b.release()


@pytest.mark.slow
def test_silent_commander_loses_claim_and_axis_holds(link: Any) -> None:
    svc, srv = link
    lost_before = srv.counters.claims_lost
    with Client(srv.command_endpoint, name="dies") as a, Client(srv.command_endpoint) as b:
        a.claim(heartbeat=False)  # a host PC that will "die": no heartbeat thread
        a.request("select_controller", name="pid")
        a.request("load_trajectory", spec={"name": "exp-sine", "params": {}})
        a.request("activate")
        a.request("start")
        assert svc.status()["reference"]["mode"] == "trajectory"
        # silence for longer than heartbeat_timeout_s
        assert wait_for(lambda: svc.status()["reference"]["mode"] == "hold",
                        3 * HEARTBEAT_S)
        st = svc.status()
        assert st["state"] == "active" and st["fault"] is None  # holding, not faulted
        # counted by the command thread when it next wakes
        assert wait_for(lambda: srv.counters.claims_lost == lost_before + 1, 1.0)
        with pytest.raises(ChannelError) as info:
            a.request("start")
        assert info.value.code == "not_claimed"
        b.claim()
        b.request("deactivate")
        b.release()
    assert svc.status()["state"] == "inactive"


@pytest.mark.slow
def test_heartbeating_commander_keeps_the_claim(link: Any) -> None:
    _, srv = link
    with Client(srv.command_endpoint) as a:
        a.claim()  # heartbeat thread at timeout / 4
        time.sleep(1.5 * HEARTBEAT_S)  # longer than a timeout
        assert not a.claim_lost
        assert a.status()["channel"]["you_hold_claim"]
        a.release()


# (payload builder, needs the claim, expected code, words the message must contain)
MALFORMED: list[tuple[str, Any, bool, str, str]] = [
    ("bad msgpack", lambda: b"\xc1\x00\x01", False, "bad_msgpack", "msgpack"),
    ("truncated msgpack", lambda: encode({"v": 1, "id": 1, "type": "status"})[:-2], False,
     "bad_msgpack", "msgpack"),
    ("not a map", lambda: encode([1, 2, 3]), False, "bad_envelope", "map"),
    ("unknown type", lambda: req("launch"), False, "unknown_type", "launch"),
    ("missing field", lambda: req("select_controller"), True, "invalid_field", "name"),
    ("mistyped field", lambda: req("select_controller", name=5), True, "invalid_field", "name"),
    ("unknown field", lambda: req("start", speed=2.0), True, "invalid_field", "speed"),
    ("NaN", lambda: req("set_gains", controller="pid", gains={"kp": math.nan}), True,
     "nonfinite", "kp"),
    ("inf", lambda: req("stream_setpoints", points=[[0.0, math.inf]]), True, "nonfinite",
     "points"),
    ("wrong version", lambda: encode({"v": 9, "id": 1, "type": "status"}), False,
     "unsupported_version", "9"),
    ("no claim", lambda: req("activate"), False, "not_claimed", "claim"),
    ("gains out of bounds", lambda: req("set_gains", controller="pid", gains={"kp": -5.0}),
     True, "gains_out_of_bounds", "kp"),
    ("unknown gain", lambda: req("set_gains", controller="pid", gains={"zeta": 1.0}), True,
     "gains_out_of_bounds", "zeta"),
    ("gain above its measured stability maximum (a fuzzed exponent bit)",
     lambda: req("set_gains", controller="proposed", gains={"gamma1": 5120.0}), True,
     "gains_out_of_bounds", "measured stability maximum"),
    ("trajectory beyond stroke",
     lambda: req("load_trajectory", spec={"name": "sine", "params": {"amplitude": 0.5}}), True,
     "trajectory_limits", "stroke"),
    ("trajectory too fast",
     lambda: req("load_trajectory", spec={"name": "sine", "params": {"amplitude": 0.01,
                                                                     "frequency": 20.0}}),
     True, "trajectory_limits", "velocity"),
    ("waypoints beyond stroke",
     lambda: req("load_trajectory", spec={"name": "waypoints", "rate_hz": 1.0,
                                          "points": [0.0, 0.5]}), True, "trajectory_limits",
     "stroke"),
    ("two frames", lambda: [b"x", req("status")], False, "bad_envelope", "frame"),
]


@pytest.mark.parametrize(("name", "build", "claim", "code", "needle"), MALFORMED,
                         ids=[m[0] for m in MALFORMED])
def test_malformed_input_is_answered_counted_and_changes_nothing(
    link: Any, name: str, build: Any, claim: bool, code: str, needle: str
) -> None:
    svc, srv = link
    with Client(srv.command_endpoint, name="bad") as c:
        if claim:
            c.claim()
        try:
            before = snapshot(svc)
            # the request side's own count (the service process sees it at the next ping)
            n_before = c.health()["channel"]["rejected_by_code"].get(code, 0)
            reply = raw_request(c, build())
            assert reply is not None, "no reply"
            assert reply["type"] == "error", reply
            assert reply["code"] == code, reply
            assert needle in reply["message"], reply["message"]
            assert snapshot(svc) == before
            health = c.health()["channel"]
            assert health["rejected_by_code"][code] == n_before + 1
        finally:
            if claim:
                c.release()
    assert svc.health()["faults"] == 0 and svc.running


def test_oversized_message_is_dropped_by_the_socket(link: Any) -> None:
    svc, srv = link
    before = snapshot(svc)
    drops_before = srv.counters.disconnects
    with Client(srv.command_endpoint) as c:
        big = msgpack.packb({"v": 1, "id": 1, "type": "status", "pad": "x" * 70_000})
        assert raw_request(c, big, timeout=0.5) is None  # dropped, never answered
    assert wait_for(lambda: srv.counters.disconnects > drops_before, 2.0)
    with Client(srv.command_endpoint) as c2:  # the server is unharmed
        assert c2.status()["state"] == before["state"]
        assert c2.health()["channel"]["disconnects"] >= drops_before + 1
    assert snapshot(svc) == before


def test_request_id_is_echoed_and_stale_replies_are_skipped(link: Any) -> None:
    _, srv = link
    with Client(srv.command_endpoint) as c:
        reply = raw_request(c, req("status", id="abc-1"))
        assert reply is not None and reply["id"] == "abc-1" and reply["re"] == "status"
        c.send_raw(req("status", id=999))  # its reply arrives before the next call's
        assert c.status()["state"]
        assert c.stale_replies == 1


def test_a_req_socket_client_works_too(link: Any) -> None:
    _, srv = link
    ctx = zmq.Context.instance()
    s = ctx.socket(zmq.REQ)
    s.linger = 0
    s.connect(srv.command_endpoint)
    try:
        s.send(req("status", id=5))
        assert s.poll(2000)
        reply = msgpack.unpackb(s.recv())
        assert reply["type"] == "ok" and reply["id"] == 5
    finally:
        s.close()


@pytest.mark.slow
def test_commander_without_explicit_heartbeats_keeps_the_loop_watchdog_fed() -> None:
    """The server feeds the loop's backup watchdog (2 x heartbeat_timeout_s of loop time)
    while its commander sends only status requests. Its own service: with the module's
    0.4 s (watchdog 0.8 s) a stall of the whole process at load ~8 (loop and server thread
    together) tripped it once, correctly: after the stall the loop runs first and sees the
    gap, as if the server thread had died. 1 s (watchdog 2 s) is sized for this machine;
    the run lasts 1.5 watchdogs."""
    with running_service({"heartbeat_timeout_s": 1.0}) as (svc, srv), \
            Client(srv.command_endpoint) as a:
        a.claim(heartbeat=False)
        a.request("select_controller", name="pid")
        a.request("activate")
        try:
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                a.status()
                time.sleep(0.1)
            st = svc.status()
            assert st["state"] == "active" and st["fault"] is None, svc.health()["last_fault"]
        finally:
            a.request("deactivate")
            a.release()
