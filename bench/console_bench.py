"""Benchmark of the operator console: what a page shows, and what it costs the loop.

    .venv/bin/python bench/console_bench.py --seconds 60 --json

One `ehss-rt serve` (deploy/sim.toml, 1 kHz, the sim rig tracking exp-sine with PID so
the loop does real work) runs throughout. A probe subscribes to its telemetry and keeps
every period's lateness_us and compute_us. Windows alternate, off / link / page / off /
link / page ... (`--rounds` of each, `--seconds` per condition in total), so a machine
that gets busier or quieter during the run affects all conditions alike:

- off: no console;
- link: `ehss-host console` running with no page open (its host-link load on the
  service: one more subscriber, `status` at 5 Hz);
- page: `ehss-host console` + headless Chromium showing the page (read-only: the bench
  itself holds the claim), on the same 2 cores as the service. On a rig the page, and
  usually the console, run on the operator's PC, not on the controller.

Reported: loop lateness p50/p99/p99.9 and compute p99 for each condition and their
ratio (target: lateness p99 on/off <= 1.2), the page's update rate (paints/s) and its
end-to-end display latency (wall-clock time of the newest drawn sample, as the loop
stamped it, to the paint; same machine's clock), and the CPU of the console server
and of the browser (percent of one core). Needs the `console` and `browser` extras and
/usr/bin/chromium.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ehss_rt.apps.demo import ServeProcess, _python_cmd
from ehss_rt.channel.client import ChannelError, Client, Telemetry

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


class Probe:
    """Every sample's (t, lateness_us, compute_us) from the service's own telemetry."""

    def __init__(self, endpoint: str) -> None:
        self.sub = Telemetry(endpoint, health=False)
        self.t: list[float] = []
        self.late: list[float] = []
        self.comp: list[float] = []
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            got = self.sub.recv(0.1)
            if got is not None and got[0] == "telemetry":
                c = got[1]["cols"]
                self.t.extend(c["t"])
                self.late.extend(c["lateness_us"])
                self.comp.extend(c["compute_us"])

    def now(self) -> float:
        return self.t[-1] if self.t else 0.0

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(self.t)
        sel = (t >= t0) & (t < t1)
        return np.asarray(self.late)[sel], np.asarray(self.comp)[sel]

    def close(self) -> None:
        self._stop.set()
        self._th.join(2.0)
        self.sub.close()


def own_cpu_s(pid: int) -> float:
    """utime + stime of one process [s] (0 once it is gone)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def tree_cpu_s(root_pid: int | None) -> float | None:
    """CPU of a process tree [s] (Chromium: browser, renderer, GPU, utility processes)."""
    if root_pid is None:
        return None
    seen: set[int] = set()
    todo = [root_pid]
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        out = subprocess.run(["pgrep", "-P", str(p)], capture_output=True, text=True).stdout
        todo += [int(c) for c in out.split()]
    return sum(own_cpu_s(p) for p in seen)


def start_console(command: str, telemetry: str, log: Path) -> tuple[subprocess.Popen, str]:
    cmd = [*_python_cmd("ehss_rt.host.cli:main"), "console", "--command", command,
           "--telemetry", telemetry, "--port", "0", "--record-dir", str(log.parent)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    line = proc.stderr.readline()
    if "http://" not in line:
        proc.kill()
        raise RuntimeError(f"console did not start: {line}")
    url = line.split("console: ", 1)[1].split()[0]
    threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()  # drain
    return proc, url


def link_window(ep: tuple[str, str], probe: Probe, seconds: float, tmp: Path
                ) -> dict[str, Any]:
    proc, _ = start_console(*ep, tmp / "console.log")
    try:
        time.sleep(2.0)  # connected, first status and batches received
        c0, w0, t0 = own_cpu_s(proc.pid), time.monotonic(), probe.now()
        time.sleep(seconds)
        wall = time.monotonic() - w0
        t1, c1 = probe.now(), own_cpu_s(proc.pid)
    finally:
        proc.terminate()
        proc.wait(10)
    return {"t": (t0, t1), "console_cpu_pct": 100 * (c1 - c0) / wall}


def on_window(pw: Any, ep: tuple[str, str], probe: Probe, seconds: float, tmp: Path,
              chromium: str) -> dict[str, Any]:
    proc, url = start_console(*ep, tmp / "console.log")
    profile = tempfile.mkdtemp(dir=tmp)
    ctx = pw.chromium.launch_persistent_context(
        profile, executable_path=chromium, args=CHROMIUM_ARGS,
        headless=True, viewport={"width": 1400, "height": 1000})
    try:
        page = ctx.pages[0] if ctx.pages else ctx.new_page()
        page.goto(url)
        page.wait_for_function("() => window.consoleStats.paints > 10", timeout=60_000)
        browser_pid = _browser_pid(profile)
        lat: list[float] = []
        j0 = page.evaluate("() => window.consoleStats.paint_js_ms_total")
        p0 = page.evaluate("() => window.consoleStats.paints")
        f0 = page.evaluate("() => window.consoleStats.frames")
        seen = p0
        c0, b0, w0 = own_cpu_s(proc.pid), tree_cpu_s(browser_pid), time.monotonic()
        t0 = probe.now()
        end = w0 + seconds
        while time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))
            s = page.evaluate("() => ({p: window.consoleStats.paints, "
                              "l: window.consoleStats.lat_log})")
            new = s["p"] - seen
            if new > 0:
                lat += s["l"][-min(new, len(s["l"])):]
            seen = s["p"]
        wall = time.monotonic() - w0
        t1 = probe.now()
        c1, b1 = own_cpu_s(proc.pid), tree_cpu_s(browser_pid)
        p1 = page.evaluate("() => window.consoleStats.paints")
        j1 = page.evaluate("() => window.consoleStats.paint_js_ms_total")
        f1 = page.evaluate("() => window.consoleStats.frames")
    finally:
        ctx.close()
        proc.terminate()
        proc.wait(10)
    return {"t": (t0, t1), "paints_per_s": (p1 - p0) / wall, "frames_per_s": (f1 - f0) / wall,
            "latency_ms": lat, "js_ms_per_paint": (j1 - j0) / max(1, p1 - p0),
            "console_cpu_pct": 100 * (c1 - c0) / wall,
            "browser_cpu_pct": None if b0 is None or b1 is None else 100 * (b1 - b0) / wall}


def _browser_pid(profile: str) -> int | None:
    """The Chromium browser process that uses this (fresh, unique) profile directory."""
    out = subprocess.run(["pgrep", "-o", "-f", "--", f"--user-data-dir={profile}"],
                         capture_output=True, text=True).stdout.split()
    return int(out[0]) if out else None


def pct(a: np.ndarray | list[float], q: float) -> float:
    return float(np.percentile(np.asarray(a, dtype=float), q)) if len(a) else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="per condition, in total")
    ap.add_argument("--rounds", type=int, default=3, help="windows per condition")
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="console-bench-"))
    cfg = tmp / "sim.toml"
    cfg.write_text((ROOT / "deploy" / "sim.toml").read_text()
                   + "\n[channel]\ncommand_port = 0\ntelemetry_port = 0\n"
                   # a stalled machine must not take the bench's claim mid-run
                   + "heartbeat_timeout_s = 10.0\n")
    per = args.seconds / args.rounds
    off: list[tuple[float, float]] = []
    link: list[dict[str, Any]] = []
    on: list[dict[str, Any]] = []
    with ServeProcess(cfg, tmp / "serve.log") as serve, sync_playwright() as pw:
        probe = Probe(serve.telemetry)
        with Client(serve.command, name="console-bench") as c:
            c.claim()
            c.request("select_controller", name="pid")
            c.request("activate")
            c.request("load_trajectory", spec={"name": "exp-sine", "params": {}}, approach=True)
            c.request("start")
            time.sleep(2.0)
            for _ in range(args.rounds):
                t0 = probe.now()
                time.sleep(per)
                off.append((t0, probe.now()))
                link.append(link_window((serve.command, serve.telemetry), probe, per, tmp))
                on.append(on_window(pw, (serve.command, serve.telemetry), probe, per, tmp,
                                    args.chromium))
            claim_lost = c.claim_lost
            with contextlib.suppress(ChannelError):
                c.release()
        probe.close()
        final = serve.stop()

    def loop_stats(windows: list[tuple[float, float]]) -> dict[str, Any]:
        late = np.concatenate([probe.window(*w)[0] for w in windows])
        comp = np.concatenate([probe.window(*w)[1] for w in windows])
        span = sum(w[1] - w[0] for w in windows)
        return {"periods": int(late.size), "periods_per_s": late.size / span if span else None,
                "lateness_us": {
            "p50": pct(late, 50), "p99": pct(late, 99), "p999": pct(late, 99.9),
            "max": float(late.max()) if late.size else None},
            "compute_us_p99": pct(comp, 99), "late_over_1ms": int((late > 1000).sum())}

    lat = [x for w in on for x in w["latency_ms"]]
    res = {
        "benchmark": "console", "seconds_per_condition": args.seconds, "rounds": args.rounds,
        "loop_without_console": loop_stats(off),
        "loop_with_console_no_page": loop_stats([w["t"] for w in link]),
        "loop_with_console": loop_stats([w["t"] for w in on]),
        "page": {"paints_per_s": float(np.mean([w["paints_per_s"] for w in on])),
                 "paints_per_s_min_window": float(min(w["paints_per_s"] for w in on)),
                 "frames_per_s": float(np.mean([w["frames_per_s"] for w in on])),
                 "js_ms_per_paint": float(np.mean([w["js_ms_per_paint"] for w in on])),
                 "latency_ms": {"p50": pct(lat, 50), "p95": pct(lat, 95), "p99": pct(lat, 99),
                                "max": max(lat) if lat else None, "n": len(lat)}},
        "console_server_cpu_pct": float(np.mean([w["console_cpu_pct"] for w in on])),
        "console_server_cpu_pct_no_page": float(np.mean([w["console_cpu_pct"] for w in link])),
        "browser_cpu_pct": (float(np.mean([w["browser_cpu_pct"] for w in on]))
                            if on[0]["browser_cpu_pct"] is not None else None),
        "load_avg": os.getloadavg(), "cpus": os.cpu_count(),
        "claim_lost_during_run": claim_lost,
        "service_loop_error": (final or {}).get("health", {}).get("loop_error"),
    }
    a = res["loop_without_console"]["lateness_us"]["p99"]
    b = res["loop_with_console"]["lateness_us"]["p99"]
    res["lateness_p99_ratio"] = b / a if a else None
    c = res["loop_with_console_no_page"]["lateness_us"]["p99"]
    res["lateness_p99_ratio_no_page"] = c / a if a else None
    if args.json:
        print(json.dumps(res))
    else:
        print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
