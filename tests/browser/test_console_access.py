"""Who may use the console, checked against a real `ehss-host console` process with
plain HTTP and WebSocket clients (no browser needed): the Host check on loopback (DNS
rebinding), the WebSocket Origin check (any web site may open a socket to 127.0.0.1),
the token on every request, and no command without the claim."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow

websockets_sync = pytest.importorskip("websockets.sync.client",
                                      reason="the 'console' extra is not installed")


def get(url: str, headers: dict[str, str] | None = None) -> tuple[int, str, Any]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read().decode(), r.headers
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(), exc.headers


def ws_url(base: str, query: str = "") -> str:
    return base.replace("http://", "ws://") + "ws" + query


def refused(url: str, **kw: Any) -> str:
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus) as ei:
        websockets_sync.connect(url, open_timeout=10, **kw).close()
    assert ei.value.response.status_code == 403
    return ei.value.response.body.decode()


def replies(ws: Any, n: int = 200) -> dict[str, Any]:
    """The first reply (frames are skipped)."""
    for _ in range(n):
        m = json.loads(ws.recv(timeout=10))
        if m["type"] == "reply":
            return m
    raise AssertionError("no reply")


@pytest.fixture(scope="module")
def token_console(service: Any, tmp_path_factory: pytest.TempPathFactory) -> Any:
    from console_harness import ConsoleProcess

    c = ConsoleProcess(service, tmp_path_factory.mktemp("console-token") / "console.log",
                       "--token", "s3cret")
    yield c
    c.stop()


def test_loopback_console_refuses_other_hosts_and_origins(console: Any) -> None:
    base = console.base
    status, body, _ = get(base, {"Host": "rebound.example:80"})
    assert status == 403 and "not this console" in body
    status, body, _ = get(base)
    assert status == 200 and "ehss-rt console" in body
    why = refused(ws_url(base), origin="http://evil.example")
    assert "origin" in why
    with websockets_sync.connect(ws_url(base), origin=base.rstrip("/"), open_timeout=10) as ws:
        first = json.loads(ws.recv(timeout=10))
        assert first["type"] == "frame"
        # no command without the claim: refused before it leaves the console
        ws.send(json.dumps({"op": "cmd", "id": 1, "control": "axis", "type": "activate"}))
        r = replies(ws)
        assert r["ok"] is False and r["code"] == "not_claimed" and r["control"] == "axis"
        # only the operations of the page are relayed
        ws.send(json.dumps({"op": "cmd", "id": 2, "type": "claim"}))
        assert replies(ws)["ok"] is True
        # a waypoint file as the page uploads it, read as `ehss-host run --waypoints` does
        ws.send(json.dumps({"op": "waypoints", "id": 5, "control": "wp", "rate": 100,
                            "text": "# x [m]\n" + "\n".join(str(i * 1e-5) for i in range(50)),
                            "filename": "ramp.txt", "duration": None, "approach": True}))
        r = replies(ws)
        assert r["ok"] is True and r["data"]["name"] == "waypoints", r
        ws.send(json.dumps({"op": "waypoints", "id": 6, "control": "wp", "rate": None,
                            "text": "0.0\n0.001\n", "filename": "ramp.txt"}))
        r = replies(ws)
        assert r["code"] == "bad_trajectory" and "needs the rate" in r["message"], r
        ws.send(json.dumps({"op": "cmd", "id": 3, "type": "stream_setpoints", "fields": {}}))
        r = replies(ws)
        assert r["code"] == "unknown_type" and "does not relay" in r["message"]
        ws.send(json.dumps({"op": "cmd", "id": 4, "type": "release"}))
        assert replies(ws)["ok"] is True
        ws.send("not json")
        assert replies(ws)["code"] == "bad_envelope"


def test_token_is_required_on_http_and_websocket(token_console: Any) -> None:
    base = token_console.base
    status, body, _ = get(base)
    assert status == 401 and "token" in body
    assert get(base + "?token=wrong")[0] == 401
    status, body, headers = get(base + "?token=s3cret")
    assert status == 200 and "ehss-rt console" in body
    cookie = headers["set-cookie"].split(";")[0]
    assert cookie == "ehss_console_token=s3cret" and "HttpOnly" in headers["set-cookie"]
    assert get(base + "static/console.js", {"Cookie": cookie})[0] == 200
    assert get(base + "static/console.js", {"Authorization": "Bearer s3cret"})[0] == 200
    assert get(base + "static/console.js")[0] == 401
    assert "token" in refused(ws_url(base))
    with websockets_sync.connect(ws_url(base, "?token=s3cret"), open_timeout=10) as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "frame"


def test_console_talks_to_a_curve_service_with_the_host_keys(
        tmp_path_factory: pytest.TempPathFactory) -> None:
    import zmq
    from console_harness import ConsoleProcess, Service

    from ehss_rt.host.keys import keygen

    if not zmq.has("curve"):
        pytest.skip("libzmq was built without CURVE support (zmq.has('curve') is False)")
    d = tmp_path_factory.mktemp("curve")
    keys = keygen(d / "keys", client="operator")
    svc = Service(d, f'curve = true\ncurve_server_secret = "{keys["server_secret"]}"\n'
                     f'curve_allow_dir = "{Path(keys["allowed"]).parent}"\n')
    svc.start()
    try:
        c = ConsoleProcess(svc, d / "console.log", "--server-key", keys["server_public"],
                           "--client-key", keys["client_secret"])
        try:
            with websockets_sync.connect(ws_url(c.base), open_timeout=10) as ws:
                for _ in range(500):
                    m = json.loads(ws.recv(timeout=10))
                    snap = m.get("snap") or {}
                    if snap.get("connected") and m.get("k"):
                        break
                assert snap["connected"] and snap["server"]["curve"] is True
                assert m["k"] and m["mm"]["x"][0]  # encrypted telemetry arrives, decimated
        finally:
            c.stop()
    finally:
        svc.stop()


def test_a_token_is_made_for_any_bind_but_loopback() -> None:
    from ehss_rt.host.console.server import choose_token

    assert choose_token("127.0.0.1", None) is None
    assert choose_token("localhost", None) is None
    assert choose_token("::1", None) is None
    made = choose_token("0.0.0.0", None)
    assert made and len(made) >= 24 and made != choose_token("192.168.1.5", None)
    assert choose_token("127.0.0.1", "given") == "given"
