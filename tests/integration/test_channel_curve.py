"""CURVE with zmq.auth and an allow-list, on real sockets: an allowed key gets in and is
encrypted end to end; an unknown key or a plain-text client gets nothing, and the refusal
is counted in health."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import zmq
from channel_harness import req, running_service, wait_for

from ehss_rt.channel.client import ChannelError, Client, Telemetry
from ehss_rt.host.keys import keygen

if not zmq.has("curve"):
    pytest.skip("libzmq was built without CURVE support (zmq.has('curve') is False)",
                allow_module_level=True)


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("keys")
    good = keygen(d, client="host-pc")
    # a second pair that is NOT in the allow-list
    stranger = keygen(d / "elsewhere", client="stranger")
    return {**good, "stranger_secret": stranger["client_secret"], "dir": str(d)}


@pytest.fixture(scope="module")
def secure(keys: dict[str, str]) -> Any:
    ch = {"curve": True, "curve_server_secret": keys["server_secret"],
          "curve_allow_dir": str(Path(keys["allowed"]).parent)}
    with running_service(ch) as pair:
        yield pair


def test_keygen_writes_zmq_auth_files_and_the_allow_list(keys: dict[str, str]) -> None:
    pub, sec = zmq.auth.load_certificate(keys["client_secret"])
    assert sec is not None and len(pub) == 40
    allowed_pub, _ = zmq.auth.load_certificate(keys["allowed"])
    assert allowed_pub == pub
    assert (Path(keys["client_secret"]).stat().st_mode & 0o077) == 0  # owner-only secret


def test_allowed_client_commands_and_receives_telemetry(secure: Any, keys: dict[str, str]
                                                        ) -> None:
    _, srv = secure
    kw = {"server_key": keys["server_public"], "client_secret": keys["client_secret"]}
    with Client(srv.command_endpoint, **kw) as c, Telemetry(srv.telemetry_endpoint, **kw) as t:
        assert c.hello()["curve"] is True
        c.claim()
        assert c.request("select_controller", name="pid")["controller"] == "pid"
        c.release()
        assert t.wait_connected(3.0)


def test_unknown_key_is_refused_and_counted(secure: Any, keys: dict[str, str]) -> None:
    svc, srv = secure
    before = srv.counters.auth_failures
    with Client(srv.command_endpoint, server_key=keys["server_public"],
                client_secret=keys["stranger_secret"], timeout=0.7) as c:
        try:  # ZAP refused the handshake: no session at all (a send once the refusal
            c.send_raw(req("status"))  # dropped the connection finds no peer: timeout)
            reply = c.recv_reply(0.7)
        except ChannelError as exc:
            assert exc.code == "timeout", exc
            reply = None
        assert reply is None
    assert wait_for(lambda: srv.counters.auth_failures > before, 3.0)
    assert svc.status()["state"] == "inactive"


def test_plain_text_client_gets_nothing(secure: Any) -> None:
    _, srv = secure
    with Client(srv.command_endpoint, timeout=0.5) as c:
        try:  # the handshake fails: the send finds no peer (timeout) or gets no reply
            c.send_raw(req("status"))
            reply = c.recv_reply(0.5)
        except ChannelError as exc:
            assert exc.code == "timeout", exc
            reply = None
        assert reply is None


def test_plain_subscriber_gets_no_telemetry(secure: Any) -> None:
    _, srv = secure
    with Telemetry(srv.telemetry_endpoint) as t:
        assert not t.wait_connected(0.8)
