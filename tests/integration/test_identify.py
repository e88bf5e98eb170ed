"""`ehss-rt identify` on the simulated rig, lock-step, through the real Service: refusal
before start (naming the limit), a fault mid-experiment (valve null, recording kept), a
fit that cannot identify (nothing written), and identification of true plants unlike the
nominal one: estimates within their intervals of the truth and within the issue's
tolerances, and the proposed controller tracking better on the identified nominal."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from ehss_sim.commission import commission_case, draw_plant
from service_doubles import FaultyRig

from ehss_rt.cli import main
from ehss_rt.config import config_from_dict, load_config
from ehss_rt.controllers.excitation import SysidGains
from ehss_rt.ident.design_check import ExcitationRefused
from ehss_rt.ident.experiment import Recording, run_experiment
from ehss_rt.rig import Command
from ehss_rt.telemetry import RING_CAPACITY

pytest.importorskip("scipy")
pytest.importorskip("tomli_w")

RIG = """
[loop]
mode = "lockstep"
[plant]
beta_e = 4.2e8
B = 2400.0
Ctl = 8e-13
m = 600.0
Fc = 300.0
tau_v = 0.003
[sensor]
x_noise_std = 2e-6
x_quant = 1e-6
p_noise_std = 2e4
p_quant = 5e3
seed = 1
"""


def _rig(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(RIG + extra)
    return p


@pytest.mark.parametrize(
    ("extra", "excitation", "limit"),
    [
        ("[supervisor]\nstroke_min = -0.003\nstroke_max = 0.003\n", "", "stroke_min/stroke_max"),
        ("[supervisor]\nvelocity_trip = 0.05\n", "", "supervisor.velocity_trip"),
        ("", "amplitude=9.5", "supervisor.u_max"),
        ("[supervisor]\nslew_v_per_s = 200.0\n", "", "supervisor.slew_v_per_s"),
    ],
)
def test_unsafe_excitation_is_refused_before_start_naming_the_limit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: str, excitation: str, limit: str
) -> None:
    out = tmp_path / "identified.toml"
    rc = main(["identify", "--config", str(_rig(tmp_path, extra)), "--duration", "5",
               "--excitation", excitation, "--out", str(out), "--json"])  # fmt: skip
    assert rc == 3
    res = json.loads(capsys.readouterr().out)
    assert res["error"]["kind"] == "refused"
    assert limit in res["error"]["message"]
    assert not out.exists() and not out.with_suffix(".csv").exists()


def test_refused_design_never_moves_the_valve(tmp_path: Path) -> None:
    cfg = load_config(_rig(tmp_path, "[supervisor]\nstroke_min = -0.003\nstroke_max = 0.003\n"))
    rig = FaultyRig.from_config(cfg)
    with pytest.raises(ExcitationRefused) as ei:
        run_experiment(cfg, SysidGains(duration_s=5.0), rig=rig)
    assert ei.value.limit == "supervisor.stroke_min/stroke_max"
    assert rig.writes > 0 and rig.plant.xv == 0.0 and rig.plant.y == 0.0  # never excited


class NanAfterActive(FaultyRig):
    """p1 = NaN from the 3000th period after the valve was first enabled."""

    def write(self, command: Command) -> None:
        if command.enable and self.arm_at < 0:
            self.arm("nan", ahead=3000)
        super().write(command)


def test_fault_stops_the_experiment_nulls_the_valve_and_keeps_the_recording(
    tmp_path: Path,
) -> None:
    cfg = load_config(_rig(tmp_path))
    rig = NanAfterActive.from_config(cfg)
    rec = run_experiment(cfg, SysidGains(duration_s=10.0), rig=rig)
    assert rec.fault is not None and rec.fault["code"] == "nonfinite_measurement"
    assert 2990 < rec.n <= 3001  # everything up to the fault, nothing after it
    assert not rec.complete
    assert rig.safe_outputs >= 1 and rig._u == 0.0  # valve at null
    path = rec.save(tmp_path / "rec.csv")
    back = Recording.load(path)
    assert back.n == rec.n and back.fault == rec.fault
    assert (back.u == rec.u).all()


def test_fit_without_excitation_is_refused_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "identified.toml"
    rc = main(["identify", "--config", str(_rig(tmp_path)), "--duration", "6",
               "--excitation", "amplitude=0", "--out", str(out), "--json"])  # fmt: skip
    assert rc == 5
    res = json.loads(capsys.readouterr().out)
    assert res["error"]["kind"] == "fit"
    assert "identifiable" in res["error"]["message"] or "converge" in res["error"]["message"]
    assert not out.exists()
    assert out.with_suffix(".csv").exists()  # the recording is kept to look at


@pytest.mark.slow
def test_identify_writes_a_config_that_serve_tune_and_simulate_take(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "identified.toml"
    rc = main(["identify", "--config", str(_rig(tmp_path)), "--duration", "12",
               "--out", str(out), "--json"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    res = json.loads(capsys.readouterr().out)
    cfg = load_config(out)  # serve's loader
    assert cfg.nominal.beta_e == pytest.approx(4.2e8, rel=0.1)
    assert cfg.nominal.m == pytest.approx(600.0, rel=0.1)
    assert cfg.plant.Fc == pytest.approx(300.0, rel=0.2)
    assert cfg.nominal.model_dump() == res["nominal"]
    assert res["validation"]["x"] >= 0.95
    assert "+-" in out.read_text().splitlines()[2]  # intervals in the header comment
    # tune and simulate lay it over their scenario presets
    from ehss_sim.study import build_config

    for sc in ("nominal", "uncertain"):
        assert build_config(sc, config_from_dict.__globals__["tomllib"].loads(out.read_text()))
    assert main(["simulate", "--config", str(out), "--controller", "proposed", "--reference",
                 "sim-multisine", "--duration", "1.5", "--json"]) == 0  # fmt: skip
    capsys.readouterr()
    # the same fit again from the kept recording: the same parameters
    rc = main(["identify", "--config", str(_rig(tmp_path)), "--from-recording",
               str(out.with_suffix(".csv")), "--json"])  # fmt: skip
    assert rc == 0
    again = json.loads(capsys.readouterr().out)
    for k, p in res["params"].items():
        assert again["params"][k]["value"] == pytest.approx(p["value"], rel=1e-9, abs=1e-12)


# Tolerances of the targets: beta_e, Ctl, m, B, flow gain 10 %, friction 20 %.
TOLERANCE = {"Kq": 0.10, "c": 0.10, "Ctl": 0.10, "m": 0.10, "B": 0.10, "Fc": 0.20}


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 5])
def test_identified_plant_within_intervals_and_tracks_better(seed: int) -> None:
    truth = draw_plant(seed)
    row = commission_case(seed, duration=20.0, track_s=6.0, truth=truth)
    assert "error" not in row, row.get("error")
    for k, tol in TOLERANCE.items():
        p = row["params"][k]
        assert abs(p["rel_error"]) <= tol, (k, p)
    # 95 % intervals. The lock-step experiment activates at a fixed period (Service.wait_at),
    # so a plant and seed give one noise realisation. Measured over 52 runs of these two
    # plants when the activation still followed the wall clock (as good as varied seeds):
    # 7 of 312 estimates outside their interval, none beyond 1.63 half-widths (once 2.2,
    # c of plant 2, in CI); but
    # the estimates are correlated (Kq-Ctl r = 0.8-0.9), so they leave together and a count
    # of "outside" is not binomial (3 of 6 outside happened in CI). Checked instead, per
    # estimate: within twice its half-width (a t(15) tail of ~7e-4) and an interval
    # narrower than the tolerance (an interval that wide would say nothing).
    for k in ("Kq", "c", "Ctl", "m", "B", "Fc"):  # K, F0: weakly identifiable (documented)
        p = row["params"][k]
        assert abs(p["value"] - p["truth"]) <= 2.0 * p["half_width"], (k, p)
        assert p["half_width"] <= TOLERANCE[k] * abs(p["value"]), (k, p)
    assert row["validation"]["x"] >= 0.95
    assert row["Me_identified_mm"] < row["Me_paper_mm"], row


FAST_TIGHT = """
[loop]
mode = "lockstep"
[plant]
beta_e = 6e8
m = 550.0
B = 1500.0
Ctl = 0.0
[sensor]
x_noise_std = 2e-6
x_quant = 1e-6
p_noise_std = 2e4
p_quant = 5e3
seed = 3
"""


@pytest.mark.slow
def test_fast_valve_tight_cylinder_is_identified_with_the_unresolved_fixed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No spool lag, no leakage, no friction: an ordinary plant, not an error. What the
    data do not resolve is fixed at its documented value (ehss_rt.ident.fit.FIXABLE),
    reported with its 95 % bound, and the fit goes on; --out DIR writes DIR/identified.toml."""
    from ehss_rt.ident.fit import FIXABLE

    rig = tmp_path / "rig.toml"
    rig.write_text(FAST_TIGHT)
    out_dir = tmp_path / "commissioned"
    out_dir.mkdir()
    rc = main(["identify", "--config", str(rig), "--duration", "12", "--out", str(out_dir),
               "--json"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    res = json.loads(capsys.readouterr().out)
    assert {"tau", "Ctl", "Fc"} <= set(res["fixed"]), res["fixed"]
    for k, f in res["fixed"].items():
        assert res["params"][k]["value"] == f["value"] == FIXABLE[k]
        assert f["bound"] >= 0.0 and f["reason"]
    assert res["fixed"]["tau"]["bound"] < 1e-3  # [s]: the data rule out a 1 ms spool
    written = out_dir / "identified.toml"
    assert res["out"] == str(written) and (out_dir / "identified.csv").exists()
    cfg = load_config(written)
    assert cfg.plant.tau_v == 0.0 and cfg.nominal.Ctl == 0.0 and cfg.nominal.Fc == 0.0
    assert cfg.nominal.beta_e == pytest.approx(6e8, rel=0.1)
    assert cfg.nominal.m == pytest.approx(550.0, rel=0.1)
    assert abs(cfg.nominal.B / 1500.0 - 1.0) <= 0.1
    assert "fixed: not resolved" in written.read_text()


def test_out_that_is_neither_a_toml_file_nor_a_directory_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["identify", "--config", str(_rig(tmp_path)), "--out", str(tmp_path / "x.txt")])
    assert rc == 2
    assert "--out" in capsys.readouterr().err


def test_a_timing_window_longer_than_the_ring_loses_no_sample(tmp_path: Path) -> None:
    """The experiment waits one timing window before activating; with a lock-step
    harness's max_consecutive_overruns (here 10,000: a window of 20,000 periods, more than
    the 16,384 the telemetry ring holds) the ring wraps during that wait. Those periods
    are not the experiment's: none of them counts as lost, every active one is recorded."""
    rig = tmp_path / "rig.toml"
    rig.write_text(RIG.replace('mode = "lockstep"',
                               'mode = "lockstep"\nmax_consecutive_overruns = 10000'))
    cfg = load_config(rig)
    assert 2 * cfg.loop.max_consecutive_overruns > RING_CAPACITY
    rec = run_experiment(cfg, SysidGains(duration_s=2.0))
    assert rec.fault is None, rec.fault
    assert rec.lost == 0
    assert rec.n == 2000 and rec.complete


def test_a_lock_step_identification_is_repeatable(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The lock-step experiment activates at a fixed period after the timing window
    (Service.wait_at), whenever the experiment's thread gets there: two runs of one
    config give the same estimates to the last bit (before, the period followed the
    thread's wall-clock polling and Coulomb friction was once resolved, once fixed)."""
    rig = tmp_path / "rig.toml"
    rig.write_text(FAST_TIGHT)
    runs = []
    for _ in range(2):
        rc = main(["identify", "--config", str(rig), "--duration", "6", "--json"])
        assert rc == 0, capsys.readouterr().err
        runs.append(json.loads(capsys.readouterr().out))
    assert runs[0]["params"] == runs[1]["params"] and runs[0]["fixed"] == runs[1]["fixed"]


def test_wait_at_is_for_a_lock_step_service_before_start() -> None:
    from ehss_rt.errors import ServiceError
    from ehss_rt.service import Service

    svc = Service(config_from_dict({}, "test"))  # real time: the period follows the clock
    with pytest.raises(ServiceError, match="lock-step"):
        svc.wait_at(100)
