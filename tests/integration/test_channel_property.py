"""Property tests on real sockets: random bytes and random valid-looking messages are each
answered exactly once with a well-formed reply, and the loop never faults."""

from __future__ import annotations

import contextlib
import math
from typing import Any

import pytest
from channel_harness import running_service
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehss_rt.channel.client import ChannelError, Client
from ehss_rt.channel.codec import encode
from ehss_rt.channel.messages import ERROR_CODES, REQUEST_MODELS

SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


@pytest.fixture(scope="module")
def link() -> Any:
    with running_service() as (svc, srv), Client(srv.command_endpoint, name="prop") as c:
        # Holding the claim lets commands reach the service's own checks too. The axis is
        # never activated here ("activate" is left out below), so nothing can move. A
        # random message that does not parse does not refresh the claim; losing it midway
        # only turns later commands into "not_claimed" replies, which are still checked.
        c.claim(heartbeat=False)  # no heartbeat thread reading replies on this socket
        yield svc, srv, c
        with contextlib.suppress(ChannelError):  # the claim may have lapsed (see above)
            c.release()


def _check_reply(reply: dict[str, Any] | None) -> None:
    assert reply is not None, "no reply"
    assert reply["v"] == 1 and reply["type"] in ("ok", "error")
    if reply["type"] == "error":
        assert reply["code"] in ERROR_CODES, reply  # every code is documented
        assert isinstance(reply["message"], str) and reply["message"]


def _no_fault(svc: Any) -> None:
    h = svc.health()
    assert svc.running and h["faults"] == 0 and h["loop_error"] is None


@pytest.mark.slow
@SETTINGS
@given(data=st.binary(min_size=1, max_size=512))
def test_random_bytes_are_answered(link: Any, data: bytes) -> None:
    svc, _, c = link
    c.send_raw(data)
    reply = c.recv_reply(2.0)
    _check_reply(reply)
    _no_fault(svc)


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=40),
    st.binary(max_size=20),
)
values = st.recursive(scalars, lambda ch: st.lists(ch, max_size=5)
                      | st.dictionaries(st.text(max_size=12), ch, max_size=5), max_leaves=20)
field_names = st.sampled_from(["name", "controller", "gains", "spec", "points", "client",
                               "params", "rate_hz", "duration", "kp", "t0", "x"])
types = st.sampled_from([*sorted(set(REQUEST_MODELS) - {"activate", "release"}), "fly", ""])
spec = st.fixed_dictionaries({
    "name": st.sampled_from(["sim-multisine", "sine", "waypoints", "nope"]),
}, optional={
    "params": st.dictionaries(st.sampled_from(["amplitude", "frequency", "omegas"]),
                              st.floats(-1, 1) | st.lists(st.floats(0, 50), max_size=3),
                              max_size=2),
    "rate_hz": st.floats(-10, 2000), "points": st.lists(st.floats(-0.2, 0.2), max_size=50),
})
messages = st.fixed_dictionaries(
    {"v": st.sampled_from([1, 1, 1, 2, "1"]), "id": st.integers(0, 2**31) | st.text(max_size=8),
     "type": types},
    optional={"name": st.sampled_from(["pid", "dsc", "proposed", "bogus"]) | values,
              "controller": st.sampled_from(["pid", "dsc", "x"]),
              "gains": st.dictionaries(st.sampled_from(["kp", "ki", "kd", "zz"]),
                                       st.floats(-1e6, 1e6) | st.just(math.nan), max_size=3),
              "spec": spec | values,
              "points": st.lists(st.lists(st.floats(-1, 1), min_size=2, max_size=2),
                                 max_size=5),
              "extra": values},
)


@pytest.mark.slow
@SETTINGS
@given(msg=messages, extra=st.dictionaries(field_names, values, max_size=2))
def test_valid_looking_messages_are_answered_once(link: Any, msg: dict[str, Any],
                                                  extra: dict[str, Any]) -> None:
    svc, _, c = link
    c.send_raw(encode({**extra, **msg}))
    reply = c.recv_reply(2.0)
    _check_reply(reply)
    assert reply["id"] == msg["id"]  # the id is echoed whenever it could be read
    assert c.recv_reply(0.0) is None  # exactly one reply
    _no_fault(svc)
    if svc.status()["state"] != "inactive":  # "reset"/"deactivate" keep it inactive
        pytest.fail(f"axis left inactive: {svc.status()['state']}")
