"""Message schemas: every request parses, and each malformed one gets the right code."""

from __future__ import annotations

import math
from typing import Any

import pytest

from ehss_rt.channel import messages as m


def req(type: str, **fields: Any) -> dict[str, Any]:
    return {"v": 1, "id": 1, "type": type, **fields}


VALID = [
    req("hello", client="rig-pc"),
    req("status"),
    req("health"),
    req("config"),
    req("claim"),
    req("release"),
    req("heartbeat"),
    req("activate"),
    req("deactivate"),
    req("select_controller", name="proposed"),
    req("set_gains", controller="pid", gains={"kp": 2000, "ki": 500.0}),
    req("load_trajectory", spec={"name": "sim-multisine", "params": {}}),
    req("load_trajectory", spec={"name": "sine", "params": {"amplitude": 0.005, "f": [1, 2]}}),
    req("load_trajectory", spec={"name": "waypoints", "rate_hz": 100, "points": [0.0, 0.001]}),
    req("start"),
    req("stop"),
    req("hold"),
    req("reset"),
    req("stream_setpoints", points=[[0.0, 0.0], [0.01, 0.001]]),
]


@pytest.mark.parametrize("msg", VALID, ids=lambda d: d["type"])
def test_every_request_type_parses(msg: dict[str, Any]) -> None:
    r = m.parse_request(msg)
    assert r.type == msg["type"] and r.id == 1


def test_every_request_model_is_listed_once() -> None:
    assert {d["type"] for d in VALID} == set(m.REQUEST_MODELS)


def test_request_args_drop_the_envelope() -> None:
    r = m.parse_request(req("select_controller", name="pid"))
    assert m.request_args(r) == {"name": "pid"}
    w = m.parse_request(next(d for d in VALID if d.get("spec", {}).get("name") == "waypoints"))
    assert m.request_args(w)["spec"] == {"name": "waypoints", "rate_hz": 100.0,
                                         "points": [0.0, 0.001], "t0": 0.0}


BAD = [
    ([1, 2], "bad_envelope", "must be a map"),
    ({"v": 1, "type": "status"}, "bad_envelope", "missing field 'id'"),
    ({"v": 1, "id": 1}, "bad_envelope", "missing field 'type'"),
    ({"v": "1", "id": 1, "type": "status"}, "bad_envelope", "'v'"),
    ({"v": 1, "id": 1.5, "type": "status"}, "bad_envelope", "'id'"),
    (req("status") | {"v": 2}, "unsupported_version", "version 2"),
    (req("fly"), "unknown_type", "'fly'"),
    (req("select_controller"), "invalid_field", "missing field 'name'"),
    (req("select_controller", name=3), "invalid_field", "'name'"),
    (req("select_controller", name="pid", extra=1), "invalid_field", "unknown field 'extra'"),
    (req("set_gains", controller="pid", gains={"kp": "2000"}), "invalid_field", "gains.kp"),
    (req("set_gains", controller="pid", gains={"kp": math.nan}), "nonfinite", "gains.kp"),
    (req("set_gains", controller="pid", gains={}), "invalid_field", "gains"),
    (req("stream_setpoints", points=[[0.0, math.inf]]), "nonfinite", "points"),
    (req("stream_setpoints", points=[[0.1, 0.0], [0.05, 0.0]]), "invalid_field", "increase"),
    (req("stream_setpoints", points=[[0.0, 0.0, 1.0]]), "invalid_field", "points"),
    (req("stream_setpoints", points=[[i * 1e-3, 0.0] for i in range(m.MAX_STREAM_POINTS + 1)]),
     "invalid_field", "points"),
    (req("load_trajectory", spec={"name": "waypoints", "rate_hz": 0, "points": [0, 1]}),
     "invalid_field", "rate_hz"),
    (req("load_trajectory", spec={"name": "waypoints", "rate_hz": 10, "points": [0, math.nan]}),
     "nonfinite", "points"),
    (req("load_trajectory", spec={"name": "waypoints", "params": {}}), "invalid_field", "rate_hz"),
    (req("load_trajectory", spec={"name": "sine", "rate_hz": 10}), "invalid_field", "rate_hz"),
    (req("load_trajectory", spec={"name": "sine", "params": {"a": -math.inf}}), "nonfinite", "a"),
    (req("load_trajectory", spec="sine"), "invalid_field", "spec"),
    (req("hello", client="x" * 100), "invalid_field", "client"),
    (req("activate", now=True), "invalid_field", "unknown field 'now'"),
]


@pytest.mark.parametrize(("msg", "code", "needle"), BAD, ids=[b[2][:30] for b in BAD])
def test_malformed_requests_get_a_code_and_a_message_naming_the_problem(
    msg: Any, code: str, needle: str
) -> None:
    with pytest.raises(m.MessageError) as info:
        m.parse_request(msg)
    assert info.value.code == code
    assert code in m.ERROR_CODES
    assert needle in info.value.message, info.value.message


def test_error_keeps_the_request_id_when_it_can_be_read() -> None:
    with pytest.raises(m.MessageError) as info:
        m.parse_request(req("select_controller") | {"id": "abc"})
    assert info.value.req_id == "abc" and info.value.re == "select_controller"


def test_bool_is_not_a_number() -> None:
    with pytest.raises(m.MessageError, match=r"gains\.kp"):
        m.parse_request(req("set_gains", controller="pid", gains={"kp": True}))
