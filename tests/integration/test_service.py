"""The service on the real simulated rig (lock-step): lifecycle and refusals, tracking,
bumpless controller switch, |u| and slew limits, trajectory limits, streamed setpoints,
gains, config errors, status/health and a clean stop."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from service_doubles import lockstep_config, make_service, sample, samples, wait_until

from ehss_rt.config import ConfigError, config_from_dict, load_config
from ehss_rt.service import OPS, Service, ServiceError
from ehss_rt.telemetry import ACTIVE, CONTROLLER_INDEX, INACTIVE, STATE_NAMES, TelemetryRing

TIMELESS_FIELDS = [f for f in TelemetryRing.FIELDS if f not in ("lateness_us", "compute_us")]

SINE = {"spec": {"name": "exp-sine"}}
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def svc():
    s = make_service()
    yield s
    s.stop()


def test_lifecycle_and_refusals(svc: Service) -> None:
    st = svc.status()
    assert st["state"] == "inactive" and st["fault"] is None
    assert svc.rig._u == 0.0  # I/O up, valve null
    with pytest.raises(ServiceError) as ei:
        svc.call("start")
    assert ei.value.code == "not_active"
    with pytest.raises(ServiceError) as ei:
        svc.call("hold")
    assert ei.value.code == "not_active"
    with pytest.raises(ServiceError) as ei:
        svc.call("fly")
    assert ei.value.code == "unknown_op"
    assert svc.call("activate")["state"] == "active"
    with pytest.raises(ServiceError) as ei:
        svc.call("start")
    assert ei.value.code == "no_trajectory"
    assert svc.call("reset")["state"] == "active"  # nothing to reset
    assert svc.call("deactivate")["state"] == "inactive"
    assert svc.call("deactivate")["state"] == "inactive"


def test_every_op_of_the_table_answers_and_the_host_link_forwards_the_claimed_ones(
    svc: Service,
) -> None:
    """Each op in the one table gets exactly one answer (a result or a coded refusal),
    never a crash; the channel server's list is the table's claimed ops, and every
    claimed op is a request of the host-link protocol."""
    from ehss_rt.channel.messages import REQUEST_MODELS
    from ehss_rt.channel.server import SERVICE_OPS

    for name in OPS:
        try:
            out = svc.call(name, {})
            assert isinstance(out, dict)
        except ServiceError as exc:
            assert exc.code != "internal", (name, exc)
    assert svc.status()["fault"] is None
    assert {n for n, op in OPS.items() if op.claimed} == SERVICE_OPS
    assert set(REQUEST_MODELS) >= SERVICE_OPS
    assert all(OPS[n].request_model is REQUEST_MODELS[n] for n in SERVICE_OPS)


def test_tracks_the_trajectory_then_holds_at_its_end(svc: Service) -> None:
    svc.call("select_controller", {"name": "proposed"})
    svc.call("activate")
    info = svc.call("load_trajectory", {"spec": {"name": "exp-sine"}, "duration": 1.25})
    assert info["bounds"]["x_max"] == pytest.approx(0.005, rel=1e-3)
    start = svc.call("start")
    assert start["duration"] == 1.25
    k0 = svc.telemetry.head
    cols = samples(svc, k0 + 500, k0 + 1100)
    assert all(s == ACTIVE for s in cols["state"])
    assert max(abs(e) for e in cols["e"]) < 2e-4  # tracks 5 mm within 0.2 mm
    assert max(abs(r) for r in cols["ref"]) > 4e-3  # the reference is really moving
    # after the end (1.25 s: sin(2.5 pi) = +5 mm) the reference holds its last value
    assert wait_until(lambda: svc.status()["reference"]["mode"] == "hold")
    assert svc.status()["reference"]["hold_x"] == pytest.approx(0.005, abs=1e-6)
    st = svc.status()
    assert st["trajectory"]["name"] == "exp-sine" and not st["trajectory"]["active"]


def test_stop_and_hold_references(svc: Service) -> None:
    svc.call("activate")
    svc.call("load_trajectory", SINE)
    svc.call("start")
    assert svc.wait_periods(200)
    assert svc.status()["reference"]["mode"] == "trajectory"
    x = svc.call("stop")["hold_x"]
    assert svc.status()["reference"] == {"mode": "hold", "hold_x": x}
    assert svc.wait_periods(300)
    assert svc.status()["x"] == pytest.approx(x, abs=5e-4)
    if abs(x) > 0.5e-3:  # the sine restarts at 0: a step, refused without an approach
        with pytest.raises(ServiceError) as ei:
            svc.call("start")
        assert ei.value.code == "trajectory_start"
    # from its t = 0 again, after an approach that starts where the axis holds (read
    # from telemetry: in lock-step the loop runs on while this thread looks)
    started = svc.call("start", {"approach": True})
    k0 = round(started["t0"] / svc.period)
    first = sample(svc, k0 + 1)
    assert started["approach_s"] > 0.0 and first["state"] == ACTIVE
    assert first["ref"] == pytest.approx(sample(svc, k0)["x"], abs=5e-4)
    h = svc.call("hold")["hold_x"]
    assert svc.status()["reference"] == {"mode": "hold", "hold_x": h}


def test_bumpless_controller_switch_while_active(svc: Service) -> None:
    """The new controller is reset from the current state and command, and the service
    adds the remaining offset (decaying with bumpless_tau_s), so the command does not
    jump at the switch even for a static law (DSC has no integrator to preload)."""
    svc.call("activate")
    svc.call("load_trajectory", SINE)
    svc.call("start")
    assert svc.wait_periods(700)
    for name in ("dsc", "proposed", "pid", "nn", "pid"):
        k0 = svc.telemetry.head
        assert svc.call("select_controller", {"name": name}) == {"controller": name}
        # the switch lands in the loop's next period after the command is taken; in
        # lock-step the loop is unpaced and runs on while this thread holds no GIL, so
        # allow up to 3000 periods for it (measured: up to 40+ with the compiled laws on
        # a quiet machine, beyond 300 once under load)
        cols = samples(svc, k0, k0 + 3000)
        idx = CONTROLLER_INDEX[name]
        ks = cols["controller"].index(idx)  # first period of the new controller
        assert ks > 0
        jump = abs(cols["u"][ks] - cols["u"][ks - 1])
        assert jump < 0.05, (name, jump, cols["u"][ks - 2 : ks + 3])
        assert all(s == ACTIVE for s in cols["state"])
        assert svc.wait_periods(600)
        k = svc.telemetry.head
        after = samples(svc, k, k + 200)
        assert max(abs(e) for e in after["e"]) < 3e-3, name  # still tracking
    assert svc.status()["controller"] == "pid"
    with pytest.raises(ServiceError) as ei:
        svc.call("select_controller", {"name": "bang-bang"})
    assert ei.value.code == "unknown_controller"


def test_u_and_slew_limits_on_every_command() -> None:
    svc = make_service(supervisor={"u_max": 1.5, "slew_v_per_s": 200.0})  # 0.2 V/period
    try:
        svc.call("activate")
        svc.call("load_trajectory", {"spec": {"name": "exp-square"}, "approach": True})
        svc.call("start")  # exp-square starts at -5 mm: after an approach move
        k0 = svc.telemetry.head
        cols = samples(svc, k0, k0 + 3000)
        u = cols["u"]
        assert max(abs(v) for v in u) <= 1.5
        assert max(abs(v) for v in u) == pytest.approx(1.5)  # the limit was reached
        du = max(abs(b - a) for a, b in itertools.pairwise(u))
        assert du <= 0.2 + 1e-12
    finally:
        svc.stop()


@pytest.mark.parametrize(
    ("spec", "sup", "word"),
    [
        ({"name": "sine", "params": {"amplitude": 0.2, "frequency": 0.01}}, {}, "stroke"),
        ({"name": "sine", "params": {"amplitude": 0.05, "frequency": 1.0}}, {}, "velocity"),
        (
            {"name": "sine", "params": {"amplitude": 0.001, "frequency": 8.0}},
            {"accel_max": 1.0},
            "acceleration",
        ),
    ],
)
def test_trajectory_outside_limits_refused_naming_the_limit(spec, sup, word) -> None:
    svc = make_service(supervisor=sup)
    try:
        with pytest.raises(ServiceError) as ei:
            svc.call("load_trajectory", {"spec": spec})
        assert ei.value.code == "trajectory_limits"
        assert ei.value.message.startswith(word)
        assert svc.status()["trajectory"] is None  # nothing was swapped in
    finally:
        svc.stop()


def test_bad_trajectory_and_gains_refused(svc: Service) -> None:
    with pytest.raises(ServiceError) as ei:
        svc.call("load_trajectory", {"spec": {"name": "zigzag"}})
    assert ei.value.code == "bad_trajectory" and "zigzag" in ei.value.message
    with pytest.raises(ServiceError) as ei:
        svc.call("load_trajectory", {"spec": {"name": "waypoints", "points": [0.0, 0.001]}})
    assert ei.value.code == "bad_trajectory" and "rate_hz" in ei.value.message
    with pytest.raises(ServiceError) as ei:
        svc.call("set_gains", {"controller": "pid", "gains": {"kp": -1.0}})
    assert ei.value.code == "bad_gains" and "kp" in ei.value.message
    with pytest.raises(ServiceError) as ei:  # inside the schema, above the measured maximum
        svc.call("set_gains", {"controller": "pid", "gains": {"kp": 50_000.0}})
    assert ei.value.code == "bad_gains" and "pid.kp = 50000 is above its measured" in (
        ei.value.message)
    out = svc.call("set_gains", {"controller": "pid", "gains": {"kp": 1500.0}})
    assert out["applied"] and out["gains"]["kp"] == 1500.0
    assert svc.core.slot.ctrl.kp == 1500.0
    # gains for a controller that is not active are kept for when it is selected
    out = svc.call("set_gains", {"controller": "dsc", "gains": {}})
    assert not out["applied"]


def test_waypoints_upload(svc: Service) -> None:
    svc.call("activate")
    pts = [0.0, 0.001, 0.002, 0.002, 0.001]
    info = svc.call(
        "load_trajectory", {"spec": {"name": "waypoints", "rate_hz": 2.0, "points": pts}}
    )
    assert info["duration"] == pytest.approx(2.0)
    svc.call("start")
    assert wait_until(lambda: svc.status()["reference"]["mode"] == "hold")
    assert svc.status()["reference"]["hold_x"] == pytest.approx(0.001)


def test_stream_setpoints_follow_and_hold_on_underrun(svc: Service) -> None:
    with pytest.raises(ServiceError) as ei:
        svc.call("stream_setpoints", {"points": [[0.1, 0.0]]})
    assert ei.value.code == "not_active"
    svc.call("activate")
    pts = [[0.01 * i, 0.0001 * i] for i in range(1, 51)]  # 10 mm/s ramp to 5 mm at 0.5 s
    out = svc.call("stream_setpoints", {"points": pts})
    assert out["accepted"] == 50 and out["t_end"] == pytest.approx(0.5)
    assert svc.status()["reference"]["mode"] == "stream"
    with pytest.raises(ServiceError) as ei:
        svc.call("stream_setpoints", {"points": [[0.6, 0.05]]})  # 450 mm/s
    assert ei.value.code == "trajectory_limits" and "velocity" in ei.value.message
    with pytest.raises(ServiceError) as ei:
        svc.call("stream_setpoints", {"points": [[0.2, 0.0]]})  # before the last point
    assert ei.value.code == "bad_args"
    assert wait_until(lambda: svc.status()["reference"].get("underrun"))
    k = svc.telemetry.head
    cols = samples(svc, k, k + 200)
    assert all(r == pytest.approx(0.005) for r in cols["ref"])  # holds the last point
    assert svc.status()["x"] == pytest.approx(0.005, abs=5e-4)
    assert svc.health()["stream"]["underruns"] == 1
    svc.call("hold")
    assert svc.status()["reference"]["mode"] == "hold"


def test_status_health_and_stop(svc: Service) -> None:
    svc.call("activate")
    assert svc.wait_periods(100)
    st = svc.status()
    assert set(st) >= {"state", "fault", "controller", "reference", "t", "seq", "trajectory"}
    assert st["seq"] > 0 and st["t"] > 0.0
    h = svc.health()
    assert h["loop"]["periods"] > 100 and h["faults"] == 0
    assert set(h["loop"]["lateness_us"]) == {"p50", "p99", "p999", "max"}
    assert set(h["loop"]["compute_us"]) == {"p50", "p99", "max"}
    assert h["rig"]["backend"] == "sim" and h["plant_us"]["p50"] > 0.0
    assert svc.call("status")["state"] == "active"
    last = sample(svc, svc.telemetry.head - 1)
    assert STATE_NAMES[last["state"]] == "active"
    final = svc.stop()
    assert final["status"]["state"] == "shutdown"
    assert final["health"]["loop"]["periods"] >= h["loop"]["periods"]
    assert not svc.rig.is_open and svc.rig._u == 0.0  # rig closed, valve null
    assert svc.stop() is final  # idempotent
    with pytest.raises(ServiceError) as ei:
        svc.call("activate")
    assert ei.value.code == "not_running"


def test_state_inactive_until_activated_even_with_configured_reference() -> None:
    svc = make_service(reference={"name": "exp-sine"})
    try:
        assert svc.wait_periods(200)
        k = svc.telemetry.head
        cols = samples(svc, k, k + 50)
        assert all(s == INACTIVE for s in cols["state"]) and all(u == 0.0 for u in cols["u"])
    finally:
        svc.stop()


# --- configuration errors: one message naming the key --------------------------------


def test_unknown_backend_refused() -> None:
    cfg = config_from_dict({"rig": {"backend": "warp-drive"}})
    with pytest.raises(ConfigError) as ei:
        Service(cfg)
    assert "rig.backend" in str(ei.value) and "warp-drive" in str(ei.value)


@pytest.mark.parametrize(
    ("toml", "key"),
    [
        ('[reference]\nname = "waypoints"\npoints = [0.0, 0.001]\n', "reference.rate_hz"),
        ("[loop]\nrate_hz = -5\n", "loop.rate_hz"),
        ("[supervisor]\nu_max = 50\n", "supervisor.u_max"),
        ("[supervisor]\nbogus = 1\n", "supervisor.bogus"),
        ('[rig.options]\nmode = "warp"\n', "rig.options.mode"),
    ],
)
def test_config_errors_name_the_key(tmp_path: Path, toml: str, key: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(toml)
    with pytest.raises(ConfigError) as ei:
        cfg = load_config(p)
        Service(cfg)
    assert key in str(ei.value)
    assert "\n" not in str(ei.value)


def test_deploy_sim_toml_is_the_default() -> None:
    cfg = load_config(ROOT / "deploy" / "sim.toml")
    assert cfg.rig.backend == "sim"
    assert cfg.loop.rate_hz == 1000.0 and cfg.loop.mode == "realtime"
    assert cfg.supervisor == config_from_dict({}).supervisor  # keys written = defaults
    assert cfg.loop == config_from_dict({}).loop


def _driven(n: int = 600) -> dict[str, list]:
    """The service's own period and ops stepped on this thread (no loop thread), so the
    commands land in the same periods every time: activate at 10, start at 20."""
    svc = Service(lockstep_config(controller={"name": "proposed"}))
    svc.rig.open()
    svc.sup.transition("start")
    for k in range(n):
        svc._period(k, k * 1e-3, 0.0)
        if k == 10:
            OPS["activate"].apply(svc, {}, None)
            OPS["load_trajectory"].apply(svc, {}, OPS["load_trajectory"].prepare(svc, SINE))
        elif k == 20:
            OPS["start"].apply(svc, {}, None)
    cols, _ = svc.telemetry.read(0, n)
    svc.rig.close()
    return cols


def test_lockstep_runs_are_deterministic() -> None:
    """Two runs, the same commands in the same periods: the same traces to the last bit
    (every field but the two timing ones)."""
    a, b = _driven(), _driven()
    for f in TIMELESS_FIELDS:
        assert a[f] == b[f], f
    assert max(a["ref"]) - min(a["ref"]) > 5e-3 and max(abs(u) for u in a["u"]) > 0.1
    assert a["state"][11:] == [ACTIVE] * (len(a["state"]) - 11)


@pytest.mark.slow
def test_no_allocation_per_period_once_the_ring_has_wrapped() -> None:
    """Drive the real per-period code on this thread (no loop thread) and count the
    interpreter's live memory blocks: after the telemetry ring has wrapped, 5,000
    closed-loop periods with the proposed controller leave no per-period garbage."""
    import gc
    import sys

    svc = Service(lockstep_config(controller={"name": "proposed"}))
    svc.rig.open()
    svc.sup.transition("start")
    n = svc.telemetry.capacity + 1000
    for k in range(10):
        svc._period(k, k * 1e-3, 0.0)
    OPS["activate"].apply(svc, {}, None)
    OPS["load_trajectory"].apply(svc, {}, OPS["load_trajectory"].prepare(svc, SINE))
    OPS["start"].apply(svc, {}, None)
    for k in range(10, n):
        svc._period(k, k * 1e-3, 0.0)
    gc.collect()
    gc.disable()
    try:
        b0 = sys.getallocatedblocks()
        for k in range(n, n + 5000):
            svc._period(k, k * 1e-3, 0.0)
        grown = sys.getallocatedblocks() - b0
    finally:
        gc.enable()
        svc.rig.close()
    assert svc.status()["state"] == "active"
    assert grown < 500, grown  # < 0.1 block per period (counters, not per-period objects)


def test_waypoints_with_start_offset_end_after_offset_plus_length(svc: Service) -> None:
    svc.call("activate")
    spec = {"name": "waypoints", "rate_hz": 10.0, "points": [0.0, 0.001], "t0": 0.3}
    info = svc.call("load_trajectory", {"spec": spec})
    assert info["duration"] == pytest.approx(0.4)
