"""The request front (channel/front.py) as the real process it is: a SIGKILL or a SIGSTOP of
it while a commander drives the axis is a lost commander (the axis holds, the claim is
gone), and a new front serves the same endpoint with the counters continued; a killed
service takes its front with it (the port is free again); a command port already taken
fails start() as it always did; ``request_process = false`` keeps the same request code
in a thread of the service."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest
import zmq
from channel_harness import raw_request, running_service, wait_for

from ehss_rt.channel.client import ChannelError, Client
from ehss_rt.procs import EHSS_RT


@pytest.fixture(scope="module")
def link() -> Any:
    # heartbeat_timeout_s 2 s, not 0.4 s: the commander sends no heartbeats (its requests
    # keep the claim), and at load ~10 a gap of 0.4 s between two of them happens
    with running_service({"heartbeat_timeout_s": 2.0, "request_process": True}) as pair:
        yield pair


def _gone(pid: int) -> bool:
    """True once `pid` has exited (a zombie not yet reaped counts as exited)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


def _front_lost_while_tracking(svc: Any, srv: Any, sig: int) -> None:
    front = srv.channel_health()["request_front"]
    endpoint = srv.command_endpoint
    with Client(endpoint, name="rig-pc") as a:
        a.claim(heartbeat=False)  # the loop's watchdog is fed by the front itself
        a.request("select_controller", name="pid")
        a.request("activate")
        # the axis may rest where the previous test held it: a smooth move there first
        a.request("load_trajectory", spec={"name": "exp-sine", "params": {}}, approach=True)
        a.request("start", approach=True)
        assert svc.status()["reference"]["mode"] == "trajectory"
        os.kill(front["pid"], sig)
        counted = srv.counters.requests  # the front's last ping (the last 50 ms are lost)
        assert wait_for(lambda: svc.status()["reference"]["mode"] == "hold", 5.0)
        st = svc.status()
        # held by the service's front-lost path (the claim's watchdog cleared), not faulted
        # by the loop's backup watchdog
        assert st["state"] == "active" and st["fault"] is None, st
        assert st["host_watchdog"]["timeout_s"] is None
        assert wait_for(lambda: srv.channel_health()["request_front"]["alive"]
                        and srv.front_pid != front["pid"], 30.0)
        assert _gone(front["pid"])  # a stopped (hung) front was killed, not left behind
        assert srv.command_endpoint == endpoint
        with pytest.raises(ChannelError) as info:  # the claim died with the front
            a.request("start")
        assert info.value.code == "not_claimed"
        ch = a.health()["channel"]
        assert ch["request_front"]["restarts"] == front["restarts"] + 1
        assert ch["requests"] > counted  # counted on from where the old front was
        assert ch["claims_lost"] >= 1
    with Client(endpoint, name="operator") as b:
        b.claim()
        b.request("deactivate")
        b.release()
    assert svc.status()["state"] == "inactive" and svc.health()["faults"] == 0


@pytest.mark.slow
def test_killed_front_is_a_lost_commander_and_comes_back(link: Any) -> None:
    _front_lost_while_tracking(*link, signal.SIGKILL)


@pytest.mark.slow
def test_hung_front_is_killed_and_replaced(link: Any) -> None:
    _front_lost_while_tracking(*link, signal.SIGSTOP)  # silent longer than 2 s


@pytest.mark.parametrize("request_process", [True, False])
def test_a_taken_command_port_fails_start_as_before(request_process: bool) -> None:
    taken = zmq.Context.instance().socket(zmq.ROUTER)
    taken.linger = 0
    port = taken.bind_to_random_port("tcp://127.0.0.1")
    try:
        with pytest.raises(OSError, match=rf"channel: cannot bind tcp://127.0.0.1:{port} /"), \
                running_service({"command_port": port, "request_process": request_process}):
            pass
    finally:
        taken.close()


def test_in_process_requests_run_the_same_code() -> None:
    with running_service({"request_process": False}) as (_, srv), \
            Client(srv.command_endpoint) as c:
        assert srv.front_pid is None
        assert c.hello()["protocol"] == 1
        reply = raw_request(c, b"\xc1")
        assert reply is not None and reply["code"] == "bad_msgpack"
        ch = c.health()["channel"]
        assert ch["request_front"] is None and ch["rejected_by_code"]["bad_msgpack"] == 1


@pytest.mark.slow
def test_a_killed_service_takes_its_front_along(tmp_path: Path) -> None:
    cfg = tmp_path / "serve.toml"
    cfg.write_text("[channel]\ncommand_port = 0\ntelemetry_port = 0\nrequest_process = true\n")
    p = subprocess.Popen([*EHSS_RT, "serve", "--config", str(cfg), "--json"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stderr is not None
        endpoint = ""
        for line in p.stderr:  # "ehss-rt serve: host link: commands tcp://...:N, ..."
            if "host link: commands " in line:
                endpoint = line.split("commands ", 1)[1].split(",", 1)[0]
                break
        assert endpoint, "serve never reported its host link"
        with Client(endpoint) as c:
            front = c.health()["channel"]["request_front"]["pid"]
        p.kill()
        p.wait(10)
        # it notices its parent is gone (checked every 50 ms) and exits: the front runs at
        # nice 5, and at load ~16 it took longer than 5 s to get there; 30 s as the restart
        assert wait_for(lambda: _gone(front), 30.0)
        free = zmq.Context.instance().socket(zmq.ROUTER)  # and the port is free again
        free.linger = 0
        try:
            free.bind(endpoint)
        finally:
            free.close()
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)



def test_front_runs_without_the_jit(link: Any) -> None:
    """The front validates requests and runs no law: it imports the gains schemas, not the
    registry, so numba is not in its sys.modules (it says so in its ready message), its
    memory maps hold none of numba's libraries, and no switch in its environment turned
    the JIT off."""
    _svc, srv = link
    front = srv.channel_health()["request_front"]
    pid = front["pid"]
    assert front["jit_loaded"] is False, front
    env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    assert not any(e.startswith(b"EHSS_RT_NO_JIT=") for e in env)
    maps = Path(f"/proc/{pid}/maps").read_text()
    assert "/numba/" not in maps
