"""The operator's path with real processes: an `ehss-rt serve` on the simulated rig and
`ehss-host` as a subprocess. A run that faults says so and exits 3 for every fault the
drill injects; every way the host app leaves (the end, Ctrl-C, SIGTERM, kill -9, a
refused start) leaves the axis holding or inactive, never tracking on its own; the
service ends the motion of a commander that releases, disconnects or goes silent;
durations and sample counts follow the service's loop rate.

The times until the status says holding/inactive are measured (printed, and written to
``leave-times.json`` in the test's tmp dir) from an in-process client polling `status`;
only the end state is asserted, never a duration.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ehss_rt.apps.demo import ServeProcess, _python_cmd
from ehss_rt.channel.client import Client, Telemetry
from ehss_rt.host.recorded_run import Recording

pytestmark = pytest.mark.slow

# The drill's words and the fault each latches (sim_backend/ehss_sim/drill.py).
DRILL_FAULTS = {"nan": "nonfinite_measurement", "out_of_range": "out_of_range",
                "stale": "stale", "status": "rig_status"}

# Timing is not under test: a loaded machine may miss many periods in a row, which must
# not latch an overrun fault in the middle of these tests.
BASE_TOML = """
[loop]
rate_hz = {rate}
max_consecutive_overruns = 100000
[rig.options]
fault_file = "{drill}"
[channel]
command_port = 0
telemetry_port = 0
heartbeat_timeout_s = 1.0
{extra}
"""
SLOW = ["--controller", "pid", "--reference", "sine", "--param", "amplitude=0.002",
        "--param", "frequency=0.2"]


def _start(d: Path, rate: float = 1000.0, extra: str = "") -> ServeProcess:
    cfg = d / "service.toml"
    # below 1 kHz: the PID (the model-based laws' filters need dt << their time
    # constants) and the plant integrated in 1 ms RK4 steps (one 50 ms step is unstable)
    ctl = "" if rate >= 1000 else (f"[plant]\nsubsteps = {round(1000 / rate)}\n"
                                   "[controller]\nname = \"pid\"\nobserver_bandwidth = 20.0\n")
    cfg.write_text(BASE_TOML.format(rate=rate, drill=d / "drill", extra=extra) + ctl)
    return ServeProcess(cfg, d / "serve.log")


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    d = tmp_path_factory.mktemp("serve")
    with _start(d) as proc:
        proc.drill = d / "drill"  # type: ignore[attr-defined]
        yield proc
        final = proc.stop()
    assert final is not None and final["health"]["loop_error"] is None


def conn(serve: ServeProcess) -> list[str]:
    return ["--command", serve.command, "--telemetry", serve.telemetry]


def host(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*_python_cmd("ehss_rt.host.cli:main"), *args],
                          capture_output=True, text=True, timeout=timeout)


def host_popen(*args: str) -> subprocess.Popen[str]:
    # Popen from Python: SIGINT is not ignored in the child (testing note on Ctrl-C)
    return subprocess.Popen([*_python_cmd("ehss_rt.host.cli:main"), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def watcher(serve: ServeProcess) -> Client:
    return Client(serve.command, timeout=5.0, name="test-watcher")


def wait_for(c: Client, pred: Any, what: str, limit_s: float = 60.0) -> dict[str, Any]:
    """Poll status until pred(status); the limit only keeps a broken run from hanging."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        st = c.status()
        if pred(st):
            return st
        time.sleep(0.005)
    raise AssertionError(f"not {what} within {limit_s} s: {c.status()}")


def tracking(st: dict[str, Any]) -> bool:
    """Tracking the trajectory itself (past any approach, at most a few seconds long)."""
    return st["state"] == "active" and st["reference"]["mode"] == "trajectory" and \
        st["reference"]["t"] > 1.5


def safe(st: dict[str, Any]) -> bool:
    return st["state"] != "active" or st["reference"]["mode"] == "hold"


def make_ready(serve: ServeProcess) -> None:
    """Fault cleared, axis inactive, nobody holding the claim."""
    with watcher(serve) as c:
        wait_for(c, lambda st: not st["channel"]["claimed"], "unclaimed")
        c.claim(heartbeat=False)
        c.request("reset")
        c.request("deactivate")
        c.release()


def record_time(tmp: Path, key: str, seconds: float) -> None:
    f = tmp.parent / "leave-times.json"
    data = json.loads(f.read_text()) if f.exists() else {}
    data[key] = round(seconds, 4)
    f.write_text(json.dumps(data, indent=1))
    print(f"{key}: {seconds * 1e3:.1f} ms until holding/inactive")


# ------------------------------------------------------------------ honest results


@pytest.mark.parametrize("word", sorted(DRILL_FAULTS))
def test_a_faulted_run_says_so_and_exits_3(serve: ServeProcess, word: str,
                                           tmp_path: Path) -> None:
    make_ready(serve)
    rec_path = tmp_path / "run.csv"
    p = host_popen("run", *conn(serve), "--reference", "exp-sine", "--duration", "6",
                   "--approach", "--record", str(rec_path), "--json")
    with watcher(serve) as c:
        wait_for(c, tracking, "tracking")
        serve.drill.write_text(word)  # type: ignore[attr-defined]
    out_s, err = p.communicate(timeout=90)
    assert p.returncode == 3, err + out_s
    out = json.loads(out_s)
    fault = out["fault"]
    assert fault["code"] == DRILL_FAULTS[word]
    assert fault["message"] and isinstance(fault["period"], int)
    assert "AXIS FAULTED" in err and DRILL_FAULTS[word] in err
    assert out["states"]["fault"] > 0 and out["states"]["active"] > 0
    assert out["samples"] == sum(out["states"].values()) < out["expected"]
    idx = out["indices"]
    assert idx["window"]["label"] == "tracking window before the fault"
    assert idx["n"] == out["states"]["active"]
    assert 0 < idx["window"]["to_s"] == pytest.approx(fault["t_run"], abs=1e-5)
    assert "diverged" not in out_s + err
    rec = Recording.load(rec_path)
    assert rec.meta["fault"]["code"] == DRILL_FAULTS[word]
    assert "on exit (end of the run" in err


def test_human_output_names_states_fault_and_window(serve: ServeProcess) -> None:
    make_ready(serve)
    p = host_popen("run", *conn(serve), "--reference", "exp-sine", "--duration", "6",
                   "--approach", "--quiet")
    with watcher(serve) as c:
        wait_for(c, tracking, "tracking")
        serve.drill.write_text("nan")  # type: ignore[attr-defined]
    out, err = p.communicate(timeout=90)
    assert p.returncode == 3, err + out
    assert "FAULTED" in out and "per state: active" in out and "fault " in out
    assert "nonfinite_measurement at period" in out
    assert "tracking window before the fault" in out
    assert "`ehss-host send reset`" in out and "diverged" not in out


def test_a_clean_run_exits_0_with_its_states(serve: ServeProcess) -> None:
    make_ready(serve)
    r = host("run", *conn(serve), "--reference", "exp-sine", "--duration", "1",
             "--approach", "--json")
    assert r.returncode == 0, r.stderr + r.stdout
    out = json.loads(r.stdout)
    assert out["states"] == {"active": 1000} and out["fault"] is None
    assert out["indices"]["window"]["label"] == "whole run"
    assert out["exit_status"] == 0


def test_a_faulted_stream_exits_3(serve: ServeProcess, tmp_path: Path) -> None:
    make_ready(serve)
    f = tmp_path / "sp.txt"
    f.write_text("".join(f"{0.5 + i * 0.01:.2f} {i * 1e-5:.6f}\n" for i in range(600)))
    p = host_popen("stream", *conn(serve), str(f), "--controller", "pid", "--approach")
    with watcher(serve) as c:
        wait_for(c, lambda st: st["reference"]["mode"] == "stream" and
                 st["reference"]["t"] > 0.2, "streaming")
        serve.drill.write_text("out_of_range")  # type: ignore[attr-defined]
    out, err = p.communicate(timeout=90)
    assert p.returncode == 3, err + out
    assert "FAULTED" in out and "out_of_range" in out and "fault " in out


def test_help_lists_the_exit_statuses() -> None:
    for args in ([], ["run"], ["stream"]):
        r = host(*args, "--help")
        assert r.returncode == 0
        for code in ("0 ", "1 ", "2 ", "3 ", "4 ", "130", "143"):
            assert f"\n  {code}" in r.stdout, (args, r.stdout)
        assert "faulted" in r.stdout


# ------------------------------------------------------------------ leaving safely


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_leaving_on_a_signal_never_leaves_the_axis_tracking(serve: ServeProcess,
                                                            sig: signal.Signals,
                                                            tmp_path: Path) -> None:
    make_ready(serve)
    p = host_popen("run", *conn(serve), "--reference", "exp-sine", "--duration", "30",
                   "--approach", "--quiet")
    with watcher(serve) as c:
        wait_for(c, tracking, "tracking")
        t = time.monotonic()
        p.send_signal(sig)
        st = wait_for(c, safe, "holding or inactive", 30.0)
        dt = time.monotonic() - t
        _, err = p.communicate(timeout=30)
        health = c.health()
        end = c.status()  # after the host app exited: what it left the axis in
    record_time(tmp_path, f"run_{sig.name}", dt)
    if sig == signal.SIGKILL:  # the service alone: the commander's connection closed
        assert p.returncode == -9
        assert st["state"] == "active" and st["reference"]["mode"] == "hold"
        assert health["channel"]["last_leave"]["why"] in ("disconnect", "silent")
        assert health["channel"]["last_leave"]["moving"] is True
    else:
        assert p.returncode == 128 + sig, err
        assert f"on exit ({sig.name}, --on-exit deactivate): stopped the motion, " \
            "deactivated the axis (valve null), released the claim" in err
        # the first safe state seen (st) may be its stop's hold, before the deactivate
        assert end["state"] == "inactive", end


def test_on_exit_hold_keeps_the_axis_holding(serve: ServeProcess, tmp_path: Path) -> None:
    make_ready(serve)
    p = host_popen("run", *conn(serve), "--reference", "exp-sine", "--duration", "30",
                   "--approach", "--quiet", "--on-exit", "hold")
    with watcher(serve) as c:
        wait_for(c, tracking, "tracking")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
        st = c.status()
    assert p.returncode == 130
    assert "--on-exit hold): stopped the motion, the axis holds at" in err
    assert st["state"] == "active" and st["reference"]["mode"] == "hold"
    assert not st["channel"]["claimed"]


def test_a_refused_start_leaves_the_axis_inactive(serve: ServeProcess) -> None:
    make_ready(serve)
    # left inactive 6 mm away from where exp-sine starts (x1d(0) = 0); with the valve
    # at null it drifts by tenths of a mm, far from the 0.5 mm start tolerance
    r = host("run", *conn(serve), "--reference", "constant", "--param", "value=0.006",
             "--duration", "0.5", "--approach", "--quiet")
    assert r.returncode == 0, r.stderr + r.stdout
    r = host("run", *conn(serve), "--reference", "exp-sine", "--duration", "2", "--quiet")
    assert r.returncode == 2, r.stderr + r.stdout
    assert "trajectory_start: start:" in r.stderr  # the start itself was refused
    assert "on exit (trajectory_start, --on-exit deactivate): stopped the motion, " \
        "deactivated the axis (valve null), released the claim" in r.stderr
    with watcher(serve) as c:
        st = c.status()
    assert st["state"] == "inactive" and not st["channel"]["claimed"]


def test_an_exception_in_the_host_app_leaves_the_axis_inactive(serve: ServeProcess) -> None:
    from ehss_rt.host.run import run_trajectory

    make_ready(serve)
    said: list[str] = []

    def progress(frac: float, rec: Recording) -> None:
        if len(rec) > 200:
            raise RuntimeError("a bug in the host app's own code")

    with Client(serve.command, timeout=5.0) as c, Telemetry(serve.telemetry) as tlm, \
            pytest.raises(RuntimeError, match="a bug"):
        run_trajectory(c, tlm, {"name": "exp-sine", "params": {}}, "proposed", 30.0,
                       approach=True, progress=progress, say=said.append)
    with watcher(serve) as w:
        st = w.status()
    assert said == ["on exit (RuntimeError, --on-exit deactivate): stopped the motion, "
                    "deactivated the axis (valve null), released the claim"]
    assert st["state"] == "inactive" and not st["channel"]["claimed"]


def test_a_lost_service_exits_4_and_says_what_the_service_does(tmp_path: Path) -> None:
    with _start(tmp_path) as proc:
        p = host_popen("run", *conn(proc), "--reference", "exp-sine", "--duration", "30",
                       "--approach", "--quiet", "--timeout", "1")
        with watcher(proc) as c:
            wait_for(c, tracking, "tracking")
        proc.proc.kill()  # the service's process dies
        out, err = p.communicate(timeout=60)
        proc.stop()
    assert p.returncode == 4, err + out
    assert "telemetry stopped before the run ended" in out
    assert "could not reach the service" in err and "on_commander_lost" in err


def _commander_moving(serve: ServeProcess, c: Client) -> None:
    c.hello()
    c.claim()
    c.request("load_trajectory", spec={"name": "exp-sine", "params": {}}, duration=30.0,
              approach=True)
    c.request("activate")
    c.request("start", approach=True)


def test_the_service_holds_when_the_commander_releases_mid_motion(
        serve: ServeProcess, tmp_path: Path) -> None:
    make_ready(serve)
    with Client(serve.command, timeout=5.0) as c, watcher(serve) as w:
        _commander_moving(serve, c)
        wait_for(w, tracking, "tracking")
        t = time.monotonic()
        rep = c.release()
        st = wait_for(w, safe, "holding")
        record_time(tmp_path, "release", time.monotonic() - t)
    assert rep == {"released": True, "left": "hold"}
    assert st["state"] == "active" and st["reference"]["mode"] == "hold"


@pytest.mark.parametrize("how", ["disconnect", "silent"])
def test_the_service_holds_when_the_commander_vanishes(serve: ServeProcess, how: str,
                                                       tmp_path: Path) -> None:
    make_ready(serve)
    with watcher(serve) as w:
        c = Client(serve.command, timeout=5.0)
        _commander_moving(serve, c)
        wait_for(w, tracking, "tracking")
        t = time.monotonic()
        if how == "disconnect":
            c.close()  # socket closed, no release: as a crashed host app's kernel does
        else:
            c.stop_heartbeat()  # connected, but nothing more is sent
        st = wait_for(w, safe, "holding", 30.0)
        record_time(tmp_path, f"commander_{how}", time.monotonic() - t)
        leave = w.health()["channel"]["last_leave"]
        if how == "silent":
            c.close()
    assert st["state"] == "active" and st["reference"]["mode"] == "hold"
    assert leave["why"] == how and leave["did"] == "hold" and leave["moving"]


def test_on_commander_lost_deactivate(tmp_path: Path) -> None:
    with _start(tmp_path, extra='on_commander_lost = "deactivate"') as proc:
        with Client(proc.command, timeout=5.0) as c, Client(proc.command, timeout=5.0) as w:
            _commander_moving(proc, c)
            wait_for(w, tracking, "tracking")
            assert w.hello()["on_commander_lost"] == "deactivate"
            rep = c.release()
            st = wait_for(w, safe, "inactive")
        proc.stop()
    assert rep["left"] == "deactivate" and st["state"] == "inactive"


# ------------------------------------------------------------------ the service's rate


@pytest.mark.parametrize("rate", [20.0, 200.0, 1000.0])
def test_durations_and_samples_follow_the_loop_rate(rate: float, tmp_path: Path) -> None:
    with _start(tmp_path, rate) as proc:
        with Client(proc.command) as c:
            hello = c.hello()
        assert hello["rate_hz"] == rate and hello["period_s"] == pytest.approx(1 / rate)
        assert hello["limits"]["velocity_max"] > 0 and hello["limits"]["stroke_max"] > 0
        npz = tmp_path / "run.npz"
        r = host("run", *conn(proc), *SLOW, "--duration", "2", "--approach", "--record",
                 str(npz), "--json")
        s = host("stream", *conn(proc), str(_ramp(tmp_path)), "--controller", "pid",
                 "--approach")
        proc.stop()
    assert r.returncode == 0, r.stderr + r.stdout
    out = json.loads(r.stdout)
    n = round(2 * rate)
    assert out["samples"] == out["expected"] == n and out["lost"] == 0
    assert out["rate_hz"] == rate and out["states"] == {"active": n}
    rec = Recording.load(npz)
    seq = rec.cols["seq"]  # one sample per loop period: 2 s are 2 * rate of them
    assert len(seq) == n and seq[-1] - seq[0] == n - 1
    assert rec.meta["rate_hz"] == rate
    assert s.returncode == 0, s.stderr + s.stdout
    assert "samples per state: active" in s.stdout


def _ramp(d: Path) -> Path:
    f = d / "ramp.txt"
    f.write_text("".join(f"{i * 0.05:.2f} {i * 2e-5:.6f}\n" for i in range(21)))
    return f


# ------------------------------------------------------------------ clear errors


def test_bad_params_name_the_accepted_ones_with_units(serve: ServeProcess) -> None:
    r = host("run", *conn(serve), "--reference", "exp-sine", "--param", "amplitude=nan",
             "--duration", "1")
    assert r.returncode == 2
    assert "amplitude=nan: not a finite number" in r.stderr and "Expecting" not in r.stderr
    r = host("run", *conn(serve), "--reference", "exp-sine", "--param", "amplitud=0.002",
             "--duration", "1")
    assert r.returncode == 2
    assert "has no parameter 'amplitud'" in r.stderr
    assert "amplitude [m], frequency [Hz], phase [rad], offset [m]" in r.stderr
    assert "__init__" not in r.stderr


def test_a_stream_away_from_the_axis_is_refused_with_the_fix(serve: ServeProcess,
                                                             tmp_path: Path) -> None:
    make_ready(serve)
    f = tmp_path / "far.txt"
    f.write_text("0 0.003\n0.5 0.003\n1.0 0.002\n")
    r = host("stream", *conn(serve), str(f), "--controller", "pid")
    assert r.returncode == 2, r.stderr + r.stdout
    assert "trajectory_start" in r.stderr and "--approach" in r.stderr
    assert "no sooner than t =" in r.stderr
    r = host("stream", *conn(serve), str(f), "--controller", "pid", "--approach",
             "--on-exit", "hold")
    assert r.returncode == 0, r.stderr + r.stdout
    assert "approach" in r.stdout
    with watcher(serve) as c:
        st = c.status()
    assert st["reference"]["hold_x"] == pytest.approx(0.002, abs=1e-9)


def test_no_message_names_a_command_that_does_not_exist(serve: ServeProcess) -> None:
    make_ready(serve)
    with watcher(serve) as c:
        c.claim(heartbeat=False)
        c.request("activate")
        c.release()
    serve.drill.write_text("nan")  # type: ignore[attr-defined]
    with watcher(serve) as c:
        wait_for(c, lambda st: st["state"] == "fault", "faulted")
    r = host("run", *conn(serve), "--reference", "exp-sine", "--duration", "1")
    assert r.returncode == 2
    assert "`ehss-host send reset`" in r.stderr and "`ehss-host reset`" not in r.stderr
    assert host("send", *conn(serve), "reset").returncode == 0


# ------------------------------------------------------------------ sysid


def test_sysid_is_no_operators_controller(serve: ServeProcess) -> None:
    make_ready(serve)
    for args in (["select_controller", '{"name": "sysid"}'],
                 ["set_gains", '{"controller": "sysid", "gains": {"amplitude_V": 1.0}}']):
        r = host("send", *conn(serve), *args)
        assert r.returncode == 2, r.stderr + r.stdout
        assert "unknown_controller" in r.stderr and "ehss-rt identify" in r.stderr
    r = host("run", *conn(serve), "--controller", "sysid", "--reference", "exp-sine",
             "--duration", "1")
    assert r.returncode == 2 and "identification excitation" in r.stderr
    with watcher(serve) as c:
        assert c.status()["state"] == "inactive"


def test_the_probe_after_a_closed_connection_is_discarded_by_the_client(
        serve: ServeProcess) -> None:
    """Another client's connection closes while a commander holds the claim: the
    commander is probed (a message with id nil), its client discards it as any reply it
    does not wait for, and it keeps the claim."""
    make_ready(serve)
    with Client(serve.command, timeout=5.0) as c:
        c.claim()
        other = Client(serve.command)
        other.hello()
        other.close()
        end = time.monotonic() + 30.0
        while c.stale_replies == 0 and time.monotonic() < end:
            c.status()  # each round trip reads (and discards) what arrived before it
        st = c.status()
        c.release()
    assert c.stale_replies > 0
    assert st["channel"]["you_hold_claim"]


# ------------------------------------------------------------------ the console's start


def test_the_consoles_start_reports_states_and_the_fault(serve: ServeProcess,
                                                         tmp_path: Path) -> None:
    """The console's service link (the page's side, without a browser): a trajectory
    started from it is reported when it ends, with samples per state and the fault."""
    from ehss_rt.host.connect import Endpoints
    from ehss_rt.host.console.link import ServiceLink

    make_ready(serve)
    link = ServiceLink(Endpoints(serve.command, serve.telemetry, timeout=5.0),
                       record_dir=tmp_path)
    link.start()
    try:
        with watcher(serve) as c:
            wait_for(c, lambda st: link.snapshot()["connected"], "console connected")
            link.command("claim")
            link.command("load_trajectory", spec={"name": "exp-sine", "params": {}},
                         duration=30.0, approach=True)
            link.command("activate")
            link.command("start", approach=True)

            def beating(pred: Any) -> Any:  # the page's heartbeats keep the claim
                return lambda st: link.command("heartbeat") is not None and pred(st)

            wait_for(c, beating(tracking), "tracking")
            serve.drill.write_text("out_of_range")  # type: ignore[attr-defined]
            wait_for(c, lambda st: link.snapshot()["last_run"] is not None, "reported")
        snap = link.snapshot()
    finally:
        link.close()
    run = snap["last_run"]
    assert run["name"] == "exp-sine" and run["states"]["active"] > 0
    assert run["fault"]["code"] == "out_of_range" and isinstance(run["fault"]["period"], int)
    line = snap["events"][-1][1]
    assert "samples per state: active" in line and "AXIS FAULTED: out_of_range" in line
    assert link.record_max_samples == 600 * 1000  # 600 s at the service's 1 kHz (hello)


def test_an_axis_configured_with_sysid_is_not_activated_over_the_link(tmp_path: Path) -> None:
    with _start(tmp_path, extra='[controller]\nname = "sysid"') as proc:
        r = host("send", *conn(proc), "activate")
        with Client(proc.command, timeout=5.0) as c:
            st = c.status()
        proc.stop()
    assert r.returncode == 2, r.stderr + r.stdout
    assert "activate: 'sysid' is the identification excitation" in r.stderr
    assert st["state"] == "inactive"
