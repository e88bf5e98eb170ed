"""`ehss-rt demo [--out DIR] [--duration S]`: the main job, end to end through the service.

1. starts `ehss-rt serve` as a real subprocess on the simulated rig (deploy/sim.toml, or
   the embedded defaults, with the paper's nominal plant case and free loopback ports);
2. runs `ehss-host run` (another subprocess) with the proposed controller on the paper's
   multi-sine 5 sin(5t) + 2 sin(12.5t) mm: claim, upload, activate, record every 1 kHz
   telemetry sample, stop, release; prints M_e / mu / sigma and writes the figure;
3. runs the offline, lock-step `ehss-rt simulate` of the same case (same maths, same
   start-up: see tests/integration/test_parity.py), compares the two traces sample by
   sample and prints how closely they agree and what the difference comes from, each
   reason measured on this run: the real-time rig's wall-clock periods (late periods
   hold the old command longer) and the measured vs true position in the indices.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

REFERENCE = "sim-multisine"
CONTROLLER = "proposed"
_ENDPOINTS = re.compile(r"host link: commands (\S+), telemetry (\S+)")




# ------------------------------------------------------------------ TOML out


# ------------------------------------------------------------------ the service process


def _python_cmd(entry: str) -> list[str]:
    """Run an entry point with this interpreter (no reliance on PATH or scripts)."""
    mod, func = entry.split(":")
    return [sys.executable, "-c", f"import sys; from {mod} import {func}; sys.exit({func}())"]


class ServeProcess:
    """`ehss-rt serve --config FILE --json` as a subprocess; learns its bound endpoints
    from its log, keeps draining its stderr into a log file, stops it with SIGINT."""

    def __init__(self, config_path: Path, log_path: Path, timeout: float = 30.0) -> None:
        cmd = [*_python_cmd("ehss_rt.cli:main"), "serve", "--config", str(config_path), "--json"]
        self.log_path = log_path
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self._log = log_path.open("w")
        self.command = self.telemetry = ""
        deadline = time.monotonic() + timeout
        assert self.proc.stderr is not None
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            self._log.write(line)
            self._log.flush()
            m = _ENDPOINTS.search(line)
            if m:
                self.command, self.telemetry = m.group(1).rstrip(","), m.group(2)
                break
        if not self.command:
            self.proc.kill()
            self.proc.wait()
            self._log.close()
            raise RuntimeError(f"ehss-rt serve did not start its host link; see {log_path}: "
                               + log_path.read_text()[-2000:])
        self._drain = threading.Thread(target=self._pump, daemon=True)
        self._drain.start()

    def _pump(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._log.write(line)
            self._log.flush()

    def stop(self, timeout: float = 15.0) -> dict[str, Any] | None:
        """SIGINT (valve null, rig closed) and the final statistics it prints as JSON."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self._drain.join(2.0)
        self._log.close()
        for line in reversed((out or "").splitlines()):
            with contextlib.suppress(ValueError):
                return json.loads(line)
        return None

    def __enter__(self) -> ServeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc.poll() is None:
            self.stop()


def service_config(path: str | None, out: Path) -> tuple[Path, str]:
    """deploy/sim.toml (or `path`, or the built-in defaults) with the paper's nominal plant
    case, the proposed controller and OS-chosen loopback ports, as one TOML in `out`."""
    from ehss_rt.config import config_from_dict
    from ehss_rt.scenario import deep_merge, scenario_sections

    src = Path(path) if path else Path("deploy/sim.toml")
    if src.is_file():
        data = tomllib.loads(src.read_text())
        source = str(src)
    elif path:
        raise FileNotFoundError(f"{path}: no such file")
    else:
        data, source = {}, "built-in defaults"
    data = deep_merge(data, scenario_sections("nominal"))
    if not path:
        # Ask for SCHED_FIFO on the loop thread: on a shared machine it keeps the 1 kHz
        # periods on time (granted as root; otherwise refused, reported, and run without).
        data = deep_merge(data, {"loop": {"sched_fifo": 50}})
    data = deep_merge(data, {"controller": {"name": CONTROLLER},
                             "channel": {"bind": "tcp://127.0.0.1", "command_port": 0,
                                         "telemetry_port": 0}})
    config_from_dict(data, source)  # refuse a bad file here, with the key named
    cfg_path = out / "service.toml"
    cfg_path.write_text(f"# written by `ehss-rt demo` from {source} + scenario 'nominal'\n"
                        + tomli_w.dumps(data))
    return cfg_path, source


# ------------------------------------------------------------------ the run


def _late_periods(rec_path: Path) -> tuple[int, int, float]:
    """(samples recorded, of which > 1 ms late, longest stall [ms]) from the recording:
    lateness column, and jumps of the loop time (a re-phased overrun skips periods)."""
    import numpy as np

    from ehss_rt.host.recorded_run import Recording

    try:
        rec = Recording.load(rec_path)
        lat, t = rec.array("lateness_us"), rec.array("t")
    except (OSError, KeyError, ValueError):
        return 0, 0, 0.0
    stall = float(np.diff(t).max() * 1e3) if t.size > 1 else 0.0
    return int(lat.size), int((lat > 1000.0).sum()), round(stall, 1)


LATE_US = 200.0  # a period this late is "late" for the agreement analysis
AFTER_LATE_S = 0.2  # and the error is followed this long after it


def trace_agreement(rec_path: Path, off_csv: Path, t_start: float) -> dict[str, Any] | None:
    """Sample-by-sample comparison of the service's recording with the offline CSV (the
    same start-up, so the same run time base: sample k at (k + 1) dt):

    - x_diff_um: max / rms |x_service - x_offline| over the measured positions;
    - late: periods more than LATE_US late, and where the service's largest error is
      relative to them;
    - Me without late: the service's M_e with AFTER_LATE_S after each late period left
      out, beside the offline M_e over the same samples;
    - quantisation: offline M_e on the measured vs the true position."""
    import numpy as np

    from ehss_rt.host.recorded_run import Recording

    try:
        rec = Recording.load(rec_path)
        t, x, ref, lat = (rec.array(k) for k in ("t", "x", "ref", "lateness_us"))
        off = np.genfromtxt(off_csv, delimiter=",", names=True)
    except (OSError, KeyError, ValueError):
        return None
    n = min(t.size, off.size)
    if n < 2:
        return None
    dt = float(t[1] - t[0]) if t.size > 1 else 1e-3
    tt = t[:n] - (t[0] - dt)
    x, ref, lat = x[:n], ref[:n], lat[:n]
    ox, oy, oxd = off["x_meas_m"][:n], off["y_m"][:n], off["xd_m"][:n]
    win = tt >= t_start - 1e-9
    e_s, e_o = np.abs(x - ref), np.abs(ox - oxd)
    late_idx = np.flatnonzero(lat > LATE_US)
    near_late = np.zeros(n, dtype=bool)
    for i in late_idx:
        near_late[i : i + round(AFTER_LATE_S / dt)] = True
    i_max = int(np.argmax(np.where(win, e_s, 0.0)))
    prior = late_idx[(late_idx <= i_max) & (late_idx > i_max - round(AFTER_LATE_S / dt))]
    keep = win & ~near_late
    xd = np.abs(x - ox)
    return {
        "x_diff_um": {"max": round(float(xd.max()) * 1e6, 3),
                      "rms": round(float(np.sqrt(np.mean(xd**2))) * 1e6, 3)},
        "ref_diff_m": float(np.abs(ref - oxd).max()),
        "late_periods": int(late_idx.size),
        "late_over_us": LATE_US,
        "lateness_max_us": round(float(lat.max()), 1),
        "Me_at_t_s": round(float(tt[i_max]), 3),
        "Me_after_late_us": None if prior.size == 0 else round(float(lat[prior].max()), 1),
        "Me_without_late_mm": {"service": float(e_s[keep].max()) * 1e3 if keep.any() else None,
                               "offline": float(e_o[keep].max()) * 1e3 if keep.any() else None},
        "offline_Me_measured_mm": float(e_o[win].max()) * 1e3,
        "offline_Me_true_mm": float(np.abs(oy - oxd)[win].max()) * 1e3,
    }


def _agreement(svc: dict[str, Any], off: dict[str, Any], serve: dict[str, Any] | None,
               late: tuple[int, int, float] = (0, 0, 0.0),
               tr: dict[str, Any] | None = None) -> tuple[dict[str, Any], str]:
    diff = {}
    for k in ("Me_mm", "mu_mm", "sigma_mm"):
        a, b = svc.get(k), off.get(k)
        if a is None or b is None:
            continue
        diff[k] = {"service": a, "offline": b, "abs_um": round(abs(a - b) * 1e3, 3),
                   "rel": round(abs(a - b) / max(abs(b), 1e-12), 3)}
    lp = ((serve or {}).get("health") or {}).get("loop") or {}
    lat = lp.get("lateness_us") or {}
    if not diff:
        return diff, "No comparison: one of the two runs gave no indices."
    n, n_late, stall = late
    parts = ["The service and `simulate` run the same maths with the same start-up "
             "(activate into a hold, the trajectory from the period after `start`); a "
             "lock-step service reproduces `simulate` sample by sample to rounding "
             "(tests/integration/test_parity.py)."]
    parts.append("Here: " + ", ".join(
        f"{k.split('_')[0]} {d['service']:.4f} vs {d['offline']:.4f} mm "
        f"({d['abs_um']:.1f} um, {d['rel'] * 100:.0f} %)" for k, d in diff.items()) + ".")
    if tr is not None:
        q_um = abs(tr["offline_Me_measured_mm"] - tr["offline_Me_true_mm"]) * 1e3
        parts.append(
            f"The recorded position differs from the offline one by {tr['x_diff_um']['max']:.1f}"
            f" um at most ({tr['x_diff_um']['rms']:.2f} um rms): the service's rig "
            f"integrates wall-clock time, so every period lasts what the loop really took "
            f"(lateness p99 {lat.get('p99', '?')} us, max {lat.get('max', '?')} us over the "
            f"service's life; recorded periods > {tr['late_over_us']:g} us late: "
            f"{tr['late_periods']}, the latest {tr['lateness_max_us']:g} us; {n_late} > 1 ms; "
            f"longest gap {stall:g} ms) and a late period holds the old valve command for longer."
        )
        wl = tr["Me_without_late_mm"]
        if tr["Me_after_late_us"] is not None and wl["service"] is not None:
            parts.append(
                f"The service's M_e (at t = {tr['Me_at_t_s']:g} s) comes "
                f"{AFTER_LATE_S * 1e3:g} ms or less after a period {tr['Me_after_late_us']:g}"
                f" us late; leaving out {AFTER_LATE_S * 1e3:g} ms after each late period, "
                f"M_e is {wl['service']:.4f} (service) vs {wl['offline']:.4f} mm (offline).")
        elif wl["service"] is not None:
            parts.append(f"No late period precedes the service's largest error (at t = "
                         f"{tr['Me_at_t_s']:g} s); outside late periods M_e is "
                         f"{wl['service']:.4f} vs {wl['offline']:.4f} mm.")
        parts.append(
            f"The service's indices use the measured (1 um-quantised) position, simulate's "
            f"the true one: on the offline run that moves M_e by {q_um:.2f} um "
            f"({tr['offline_Me_measured_mm']:.4f} vs {tr['offline_Me_true_mm']:.4f} mm).")
    else:
        parts.append(f"No sample-by-sample comparison (offline trace missing); {n_late} of "
                     f"{n} recorded periods > 1 ms late.")
    return diff, " ".join(parts)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = float(args.duration)
    # the same index window as `compare`: the multi-sine's first second is its start-up
    t_start = min(1.0, 0.5 * duration)
    cfg_path, source = service_config(args.config, out)
    rec_path, plot_path = out / "run.csv", out / "run.png"
    off_csv = out / "offline.csv"
    say = (lambda *a: None) if args.json else (lambda *a: print(*a, flush=True))
    say(f"[1/3] starting the service: ehss-rt serve --config {cfg_path} (from {source})")
    with ServeProcess(cfg_path, out / "serve.log") as serve:
        say(f"      host link: commands {serve.command}, telemetry {serve.telemetry}")
        say(f"[2/3] ehss-host run --controller {CONTROLLER} --reference {REFERENCE} "
            f"--duration {duration:g} --record {rec_path} --plot {plot_path}")
        host = subprocess.run(
            [*_python_cmd("ehss_rt.host.cli:main"), "run", "--command", serve.command,
             "--telemetry", serve.telemetry, "--reference", REFERENCE, "--controller",
             CONTROLLER, "--duration", str(duration), "--t-start", str(t_start), "--record",
             str(rec_path), "--plot", str(plot_path), "--json"]
            + (["--quiet"] if args.json else []),
            stdout=subprocess.PIPE, text=True, timeout=duration + 120)
        final = serve.stop()
    try:
        svc_res = json.loads(host.stdout)
    except ValueError:
        print(f"ehss-rt demo: ehss-host run failed (exit {host.returncode}):\n{host.stdout}",
              file=sys.stderr)
        return 1
    say(f"[3/3] offline: ehss-rt simulate --controller {CONTROLLER} --reference {REFERENCE} "
        f"--duration {duration:g} --t-start {t_start:g} --config {cfg_path} --csv {off_csv} "
        "--json")
    sim = subprocess.run(
        [*_python_cmd("ehss_rt.cli:main"), "simulate", "--controller", CONTROLLER,
         "--reference", REFERENCE, "--duration", str(duration), "--t-start", str(t_start),
         "--config", str(cfg_path), "--csv", str(off_csv), "--json"],
        stdout=subprocess.PIPE, text=True, timeout=600)
    try:
        off = json.loads(sim.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        off = {"error": f"simulate failed (exit {sim.returncode})"}
    idx = svc_res.get("indices") or {}
    tr = trace_agreement(rec_path, off_csv, t_start)
    diff, sentence = _agreement(idx, off, final, _late_periods(rec_path), tr)
    summary = {
        "reference": REFERENCE, "controller": CONTROLLER, "duration_s": duration,
        "index_window_s": [t_start, duration], "config": str(cfg_path),
        "service": {"indices": idx, "samples": svc_res.get("samples"),
                    "expected": svc_res.get("expected"), "lost": svc_res.get("lost"),
                    "record": svc_res.get("record"), "plot": svc_res.get("plot"),
                    "loop": ((final or {}).get("health") or {}).get("loop")},
        "offline": off, "agreement": diff, "traces": tr, "explanation": sentence,
        "host_exit": host.returncode,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        print()
        print(f"{CONTROLLER} on {REFERENCE} (5 sin(5t) + 2 sin(12.5t) mm), indices over "
              f"t = {t_start:g}-{duration:g} s:")
        print(f"  {'':<28}{'M_e [mm]':>10}{'mu [mm]':>10}{'sigma [mm]':>12}{'max|u| [V]':>12}")
        for name, d in (("service (recorded telemetry)", idx), ("offline simulate", off)):
            print(f"  {name:<28}" + "".join(
                f"{d.get(k, float('nan')) if d.get(k) is not None else float('nan'):>{w}.4f}"
                for k, w in (("Me_mm", 10), ("mu_mm", 10), ("sigma_mm", 12), ("u_max_V", 12))))
        print(f"  samples recorded {svc_res.get('samples')} of {svc_res.get('expected')}, "
              f"lost {svc_res.get('lost')}")
        print(f"  recording {svc_res.get('record')}, figure {svc_res.get('plot')}, "
              f"summary {out / 'summary.json'}")
        print()
        print(sentence)
    return 0 if host.returncode == 0 and svc_res.get("lost") == 0 else 1
