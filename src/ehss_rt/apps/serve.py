"""`ehss-rt serve --config FILE [--duration S] [--activate] [--json]`: run the controller
service until stopped (SIGINT/SIGTERM) or for S seconds.

Without --config the built-in defaults are used (the same as deploy/sim.toml: the
simulated rig). With --activate the axis is activated at start, once the loop has kept
time for one window (``[supervisor] timing_window_s``), and follows the configured
``[reference]``; otherwise it waits inactive (valve null) for a host to command it over
the host link (``[channel]``, on unless ``enabled = false`` or --no-channel).
On exit: valve null, rig closed, final statistics printed (JSON with --json).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from typing import Any

from ehss_rt.config import load_config
from ehss_rt.service import Service, ServiceError
from ehss_rt.telemetry import STATE_NAMES


def _log(msg: str) -> None:
    print(f"ehss-rt serve: {msg}", file=sys.stderr, flush=True)


def _tracking(svc: Service) -> dict[str, Any]:
    """Tracking error over the samples still in the ring while the axis was active."""
    ring = svc.telemetry
    cols, _ = ring.read(ring.head - ring.capacity + 1, ring.capacity)
    active = STATE_NAMES.index("active")
    e = [abs(v) for v, s in zip(cols["e"], cols["state"], strict=True) if s == active]
    if not e:
        return {"samples": 0}
    return {
        "samples": len(e),
        "window_s": round(len(e) * svc.period, 3),
        "max_abs_e_mm": round(max(e) * 1e3, 4),
        "mean_abs_e_mm": round(sum(e) / len(e) * 1e3, 4),
    }


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    svc = Service(cfg)
    stop = threading.Event()
    got: list[str] = []

    def on_signal(signum: int, _frame: object) -> None:
        got.append(signal.Signals(signum).name)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    channel = None
    link_s: dict[str, float] = {}  # host link start/stop: the loop runs meanwhile
    blackbox = None
    crashed = False
    refused = False  # --activate: the activation or the start was refused
    try:
        try:
            svc.start()
        except ServiceError as exc:
            _log(f"cannot start: {exc}")
            return 3
        rt = svc.health()["loop"]["rt"]
        if svc.rig_source.get("note"):
            _log(f"SIMULATOR: {svc.rig_source['note']} (a real rig needs [rig] backend = ...)")
        _log(
            f"rig {cfg.rig.backend} ({svc.rig.stats().get('mode', '')}), loop "
            f"{cfg.loop.rate_hz:g} Hz {cfg.loop.mode}, controller {cfg.controller.name} "
            f"(gains: {svc.core.slot.ctrl.gains_source}); "
            f"rt: "
            + ", ".join(f"{k} asked {v['asked']} granted {v['granted']}" for k, v in rt.items())
        )
        if cfg.blackbox.dir:  # every latched fault leaves a file
            from ehss_rt.blackbox import BlackBox

            blackbox = BlackBox(svc, cfg.blackbox)
            blackbox.start()
            _log(f"black box: {cfg.blackbox.dir}")
        if cfg.channel.enabled and not args.no_channel:
            from ehss_rt.channel.server import ChannelServer

            channel = ChannelServer(svc, cfg.channel)
            t_link = time.monotonic()
            try:
                channel.start()
            except (OSError, ValueError) as exc:
                _log(f"host link: {exc}")
                svc.stop()
                return 3
            _log(
                f"host link: commands {channel.command_endpoint}, "
                f"telemetry {channel.telemetry_endpoint}"
            )
            if channel.insecure:
                _log(channel.insecure)
            link_s["start"] = round(time.monotonic() - t_link, 3)
        t_begin = time.monotonic()  # --duration counts from here, or from the activation
        wait_s = 0.0  # how long the activation waited
        if args.activate:
            # activation at start waits until the loop has kept time for one window
            # ([supervisor] timing_window_s): a cold process's first periods are late
            why = svc.wait_keeping_time(10.0 + svc.sup.timing.window * svc.period)
            if why:
                _log(f"activate: still waiting for the loop to keep time: {why}")
            try:
                spec = cfg.reference.model_dump(exclude_none=True)
                # approach: a reference that does not start where the axis is gets a
                # smooth move there first (else refused: trajectory_start); loaded before
                # the activation, so that a refused one never arms the valve
                svc.call("load_trajectory", {"spec": spec, "approach": True})
                svc.call("activate")
                # --duration counts from here; the wait before it (the loop keeping time,
                # the trajectory's checks) is reported as activation_wait_s
                wait_s = round(time.monotonic() - t_begin, 3)
                t_begin = time.monotonic()
                svc.call("start")
                _log(f"active, tracking {cfg.reference.name}")
            except ServiceError as exc:
                refused = True
                _log(f"--activate refused: {exc}")
        t_end = None if args.duration is None else t_begin + args.duration
        last = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if t_end is not None and now >= t_end:
                break
            stop.wait(0.2 if t_end is None else max(0.0, min(0.2, t_end - now)))
            if not svc.running:
                _log(f"loop stopped: {svc.loop_error}")
                crashed = True
                break
            if not args.json and time.monotonic() - last >= 5.0:
                last = time.monotonic()
                st = svc.status()
                _log(
                    f"t={st['t']:.1f} s state={st['state']} x={st['x'] * 1e3:.3f} mm "
                    f"u={st['u']:.3f} V fault={st['fault'] and st['fault']['code']}"
                )
    finally:
        if channel is not None:
            t_link = time.monotonic()
            channel.stop()
            link_s["stop"] = round(time.monotonic() - t_link, 3)
        final = svc.stop()
        if blackbox is not None:
            blackbox.stop()
            final["blackbox"] = blackbox.health()
        for s, h in old.items():
            signal.signal(s, h)
    final["tracking"] = _tracking(svc)
    final["host_link_s"] = link_s
    final["activation_wait_s"] = wait_s
    final["signal"] = got[0] if got else None
    h = final["health"]
    lp = h["loop"]
    if args.json:
        print(json.dumps(final, default=str))
    else:
        print(
            f"stopped{' on ' + got[0] if got else ''}: {lp['periods']} periods, "
            f"lateness p50/p99/max {lp['lateness_us']['p50']}/{lp['lateness_us']['p99']}/"
            f"{lp['lateness_us']['max']} us, compute p50/p99 {lp['compute_us']['p50']}/"
            f"{lp['compute_us']['p99']} us, overruns {h['overruns']}, faults {h['faults']}, "
            f"tracking {final['tracking']}, valve null, rig closed"
        )
    if crashed:
        return 1
    fault = h["last_fault"] if h["faults"] else None  # the stop's shutdown clears status
    if args.activate and (refused or fault is not None):
        # a run that was to move the axis and did not, or faulted, is not a success
        if fault is not None:
            _log(f"axis faulted ({h['faults']} latched), last: {fault['code']}: "
                 f"{fault['message']}")
        return 3
    return 0
