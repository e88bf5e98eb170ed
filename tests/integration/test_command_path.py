"""Where a host command goes, with real sockets against a real service: a heartbeat is
answered by the host link without waiting for a period, the loop's backup watchdog is
fed by posting (never by blocking the command thread), and the per-stage times the
channel bench reads are recorded in order for each kind of request."""

from __future__ import annotations

import pytest
from channel_harness import running_service, wait_for

from ehss_rt.channel.client import Client
from ehss_rt.errors import ServiceError


@pytest.mark.slow
def test_heartbeat_is_answered_without_a_loop_period() -> None:
    # heartbeat_timeout_s 60 s: the server's own backup-watchdog feed comes every 15 s,
    # so between the claim's first feed and the end, the loop applies nothing
    with running_service({"heartbeat_timeout_s": 60.0}) as (svc, srv), \
            Client(srv.command_endpoint) as c:
        c.claim(heartbeat=False)
        # the claim arms the watchdog (set_host_watchdog) and the first feed follows
        assert wait_for(lambda: svc.commands_applied >= 2, 5.0)
        applied = svc.commands_applied
        for _ in range(20):
            assert c.request("heartbeat")["claimed"] is True
        assert svc.commands_applied == applied  # none of them went through the loop
        assert c.status()["channel"]["you_hold_claim"]
        assert c.status()["host_watchdog"]["timeout_s"] == 120.0
        c.release()


@pytest.mark.slow
def test_post_queues_for_the_loop_without_waiting() -> None:
    with running_service() as (svc, _srv):
        before = svc.commands_applied
        svc.post("heartbeat")
        assert wait_for(lambda: svc.commands_applied == before + 1, 5.0)
        with pytest.raises(ServiceError) as info:
            svc.post("status")  # answered on the caller's thread: nothing to post
        assert info.value.code == "unknown_op"
        with pytest.raises(ServiceError):
            svc.post("set_host_watchdog", {"timeout_s": -1.0})  # prepare refuses it
        assert svc.commands_applied == before + 1


@pytest.mark.slow
def test_stage_times_are_recorded_in_order_per_request() -> None:
    with running_service() as (_svc, srv), Client(srv.command_endpoint, name="tracer") as c:
        srv.trace_stages(keep=100)
        c.hello()
        c.claim(heartbeat=False)
        c.request("status")
        c.request("set_gains", controller="pid", gains={"kp": 2000.0})
        c.release()
        got = {st["type"]: st for st in srv.stages or () if st["client"] == "tracer"}
    status, gains = got["status"], got["set_gains"]
    assert status["recv"] <= status["parsed"] <= status["answered"] <= status["sent"]
    assert "queued" not in status and "applied" not in status  # answered on the channel
    order = [gains[k] for k in ("recv", "parsed", "queued", "applied", "answered", "sent")]
    assert order == sorted(order) and order[0] > 0.0
    # the deadline the loop waited for at receipt is on the same clock, within a period
    assert abs(gains["recv"] - gains["deadline"]) < 2 * srv.service.period
