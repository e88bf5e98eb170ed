"""ehss-host: the host PC's side of the ehss-rt link (run, record, watch, stream, keys).

Subcommands: status, run and record, watch, stream setpoints, console (web page), keygen,
send. Everything
here is also usable as a library:
ehss_rt.channel.client (Client, Telemetry), ehss_rt.host.run (run_trajectory),
ehss_rt.host.recorded_run (Recording), ehss_rt.host.plot (plot_recording).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ehss_rt import __version__
from ehss_rt.channel.client import ChannelError
from ehss_rt.host.connect import add_connection_args, endpoints_from_args


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2, sort_keys=True, default=str))


# ---------------------------------------------------------------------------- status


def cmd_status(args: argparse.Namespace) -> int:
    ep = endpoints_from_args(args)
    with ep.client() as c:
        hello = c.hello()
        st = c.status()
        health = c.health()
    if args.json:
        _print_json({"hello": hello, "status": st, "health": health})
        return 0
    print(f"{hello.get('server')} {hello.get('version')} (protocol {hello.get('protocol')}) "
          f"at {ep.command}{'  CURVE' if hello.get('curve') else ''}, loop "
          f"{float(hello.get('rate_hz') or 0.0):g} Hz")
    note = (st.get("rig") or {}).get("note")
    if note:
        print(f"  SIMULATOR: {note}")
    for k in sorted(st):
        if k != "config":
            print(f"  {k:<18} {st[k]}")
    ch = health.get("channel", {})
    print(f"  channel: {ch.get('clients')} client(s), commander {ch.get('commander')}, "
          f"{ch.get('rejected')} rejected, {ch.get('telemetry_samples')} samples sent")
    return 0


# ---------------------------------------------------------------------------- run


def _read_columns(path: str) -> list[list[float]]:
    from ehss_rt.reference.waypoints import WaypointError, read_columns

    try:
        return read_columns(Path(path).read_text(), path)
    except WaypointError as exc:
        raise SystemExit(str(exc)) from None


def waypoints_spec(path: str, rate_hz: float | None) -> dict[str, Any]:
    """--waypoints FILE [--rate HZ] as a trajectory spec (reference.waypoints)."""
    from ehss_rt.reference.waypoints import WaypointError, parse_waypoints

    try:
        return parse_waypoints(Path(path).read_text(), rate_hz, source=path)
    except WaypointError as exc:
        raise SystemExit("--waypoints with one column needs --rate HZ" if exc.needs_rate
                         else str(exc)) from None


def _err(text: str) -> None:
    print(f"ehss-host: {text}", file=sys.stderr, flush=True)


def _fault_line(f: dict[str, Any]) -> str:
    at = f" at t = {f['t_run']:.3f} s into the run" if f.get("t_run") is not None else ""
    return (f"AXIS FAULTED{at}: {f.get('code')} at period {f.get('period')}: "
            f"{f.get('message')} (reaction {f.get('reaction')}; clear it with "
            "`ehss-host send reset`)")


def cmd_run(args: argparse.Namespace) -> int:
    from ehss_rt.host.params import parse_params
    from ehss_rt.host.run import progress_bar, run_trajectory

    if args.waypoints:
        spec = waypoints_spec(args.waypoints, args.rate)
    else:
        spec = {"name": args.reference, "params": parse_params(args.reference, args.param)}
    ep = endpoints_from_args(args)
    show = None if (args.quiet or args.json) else progress_bar()
    streaming = bool(args.record) and args.record.endswith(".mcap")  # crash-safe
    writer = None
    if streaming:  # written as it records
        from ehss_rt.telemetry_mcap import McapWriter

        def mcap_writer(fields: tuple[str, ...], meta: dict[str, Any]) -> McapWriter:
            return McapWriter(args.record, fields, meta)

        writer = mcap_writer

    with ep.client() as c, ep.telemetry_sub() as tlm:
        res = run_trajectory(c, tlm, spec, args.controller, args.duration,
                             t_start=args.t_start, progress=show, approach=args.approach,
                             meta={"host_command": " ".join(sys.argv)}, writer=writer,
                             on_exit=args.on_exit, say=_err)
    rec = res.recording
    out: dict[str, Any] = {"controller": args.controller, "reference": spec["name"],
                           "duration_s": args.duration, **res.summary()}
    if args.record:
        out["record"] = args.record if streaming else str(rec.save(args.record))
    if args.plot and len(rec):
        from ehss_rt.host.plot import plot_recording
        from ehss_rt.host.recorded_run import Recording

        title = f"{args.controller} on {spec['name']} (service, recorded telemetry)"
        shown = Recording.load(args.record) if streaming else rec
        out["plot"] = str(plot_recording(shown, args.plot, title))
    if args.json:
        _print_json(out)
    else:
        idx = res.indices or {}
        states = ", ".join(f"{k} {v}" for k, v in res.states.items()) or "none"
        verdict = "FAULTED" if res.fault else ("INCOMPLETE" if res.status else "ok")
        print(f"{args.controller} on {spec['name']}: {verdict}: {len(rec)} of {res.expected} "
              f"samples at {res.rate_hz:g} Hz, {res.lost} lost; per state: {states}")
        if res.fault:
            print(f"  {_fault_line(res.fault)}")
        if idx:
            w = idx.get("window") or {}
            span = (f"t {idx['t_start_s']:g} .. {w['to_s']:.3f} s" if w.get("to_s") is not None
                    else f"t >= {idx['t_start_s']:g} s")
            print(f"  {w.get('label', 'window')} ({span}, {idx['n']} samples): "
                  f"M_e = {idx['Me_mm']:.4f} mm   mu = {idx['mu_mm']:.4f} mm   "
                  f"sigma = {idx['sigma_mm']:.4f} mm   max|u| = {idx['u_max_V']:.3f} V")
        for k in ("record", "plot"):
            if k in out:
                print(f"  {k}: {out[k]}")
        for n in res.notes:
            print(f"  note: {n}")
    if res.fault and args.json:
        _err(_fault_line(res.fault))
    return res.status


# ---------------------------------------------------------------------------- record


def cmd_record(args: argparse.Namespace) -> int:
    from ehss_rt.host.record import record, stop_on_signals

    stop = stop_on_signals()
    ep = endpoints_from_args(args)
    try:
        with ep.client() as c, ep.telemetry_sub(health=False) as tlm:
            out = record(c, tlm, args.out, seconds=args.seconds, rotate_mb=args.rotate_mb,
                         rotate_s=args.rotate_s, stop=stop)
    except ValueError as exc:
        print(f"ehss-host record: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _print_json(out)
    else:
        print(f"recorded {out['samples']} samples ({out['lost']} lost) into "
              f"{len(out['files'])} file(s): {', '.join(out['files'])}")
    return 0 if out["lost"] == 0 else 1


# ---------------------------------------------------------------------------- blackbox


def cmd_blackbox(args: argparse.Namespace) -> int:
    from ehss_rt.blackbox import list_files

    if args.action == "list":
        rows = list_files(args.target)
        if args.json:
            _print_json(rows)
        for r in [] if args.json else rows:
            print(f"{r['file']}  {r['code']} at period {r['period']}  {r['samples']} samples"
                  f"  lost {r['lost']}  {r['message']}")
        return 0
    from ehss_rt.host.plot import plot_recording
    from ehss_rt.host.recorded_run import Recording

    rec = Recording.load(args.target)
    bb = rec.meta.get("blackbox") or {}
    out = args.out or str(Path(args.target).with_suffix(".png"))
    title = f"black box: {bb.get('code')} at period {bb.get('period')}"
    print(plot_recording(rec, out, title))
    return 0


# ---------------------------------------------------------------------------- watch


def cmd_watch(args: argparse.Namespace) -> int:
    ep = endpoints_from_args(args)
    with ep.client() as c:
        hello = c.hello()
    states = hello.get("state_names") or []
    ctrls = hello.get("controller_names") or []
    faults = hello.get("fault_codes") or []

    def name(tab: list[str], i: int) -> str:
        return tab[i] if 0 <= i < len(tab) else str(i)

    end = time.monotonic() + args.seconds if args.seconds else float("inf")
    tty = sys.stdout.isatty()
    with ep.telemetry_sub() as tlm:
        last_print = 0.0
        while time.monotonic() < end:
            got = tlm.recv(0.2)
            if got is None:
                continue
            kind, msg = got
            if kind == "health":
                ch = msg.get("channel", {})
                print(f"health: clients {ch.get('clients')} rejected {ch.get('rejected')} "
                      f"lost {tlm.lost}", flush=True)
                continue
            if time.monotonic() - last_print < args.every:
                continue
            last_print = time.monotonic()
            cols = msg["cols"]
            j = -1
            line = (f"seq {cols['seq'][j]:>9}  {name(states, cols['state'][j]):<8} "
                    f"{name(ctrls, cols['controller'][j]):<9} x {cols['x'][j] * 1e3:+8.3f} mm  "
                    f"ref {cols['ref'][j] * 1e3:+8.3f} mm  e {cols['e'][j] * 1e3:+7.3f} mm  "
                    f"u {cols['u'][j]:+6.2f} V  late {cols['lateness_us'][j]:6.0f} us  "
                    f"fault {name(faults, cols['fault'][j])}")
            print(("\r" + line) if tty else line, end="" if tty else "\n", flush=True)
    if tty:
        print()
    return 0


# ---------------------------------------------------------------------------- stream


def cmd_stream(args: argparse.Namespace) -> int:
    """Stream a file of `t_s x_m` setpoints, keeping the service's buffer `--lead` ahead."""
    from ehss_rt.channel.messages import MAX_STREAM_POINTS
    from ehss_rt.host.stream import stream_points

    rows = _read_columns(args.file)
    if any(len(r) < 2 for r in rows):
        raise SystemExit(f"{args.file}: every row needs t [s] and x [m]")
    pts = [[r[0], r[1]] for r in rows]
    ep = endpoints_from_args(args)
    with ep.client() as c, ep.telemetry_sub() as tlm:
        res = stream_points(c, tlm, pts, controller=args.controller, lead=args.lead,
                            approach=args.approach, on_exit=args.on_exit,
                            max_chunk=MAX_STREAM_POINTS, say=_err)
    states = ", ".join(f"{k} {v}" for k, v in res.states.items()) or "none"
    extra = f" (after a {res.approach_s:.3f} s approach)" if res.approach_s else ""
    print(f"streamed {res.sent} setpoints over {res.duration_s:.3f} s{extra}; "
          f"{'FAULTED' if res.fault else 'ok'}; samples per state: {states}")
    if res.fault:
        print(f"  {_fault_line(res.fault)}")
        _err(_fault_line(res.fault))
    for n in res.notes:
        print(f"  note: {n}")
    return res.status


# ---------------------------------------------------------------------------- others


def cmd_keygen(args: argparse.Namespace) -> int:
    from ehss_rt.host.keys import keygen

    out = keygen(args.dir, client=args.client, force=args.force)
    if args.json:
        _print_json(out)
    else:
        for k, v in out.items():
            print(f"{k:<15} {v}")
        print(f"service: [channel] curve = true, curve_server_secret = \"{out['server_secret']}\","
              f" curve_allow_dir = \"{Path(out['allowed']).parent}\"")
        print(f"host:    --server-key {out['server_public']} --client-key {out['client_secret']}")
    return 0


def cmd_send(args: argparse.Namespace) -> int:
    """Claim, send one request, release (reset, hold, stop, deactivate, set_gains, ...)."""
    fields = json.loads(args.fields) if args.fields else {}
    ep = endpoints_from_args(args)
    with ep.client() as c:
        c.hello()
        if args.type not in ("hello", "status", "health"):
            c.claim()
        try:
            data = c.request(args.type, **fields)
        finally:
            if c._hb_thread is not None:
                c.release()
    _print_json(data)
    return 0


def cmd_console(args: argparse.Namespace) -> int:
    from ehss_rt.host.console.server import serve_console

    return serve_console(endpoints_from_args(args), args.host, args.port, args.token,
                         args.open, args.record_dir, args.window, service_config=args.config)


def _add_on_exit(p: argparse.ArgumentParser) -> None:
    from ehss_rt.host.exits import ON_EXIT

    p.add_argument("--on-exit", choices=ON_EXIT, default="deactivate",
                   help="how the axis is left on every way out (the end, Ctrl-C, SIGTERM, "
                   "an error, a refused command): stop the motion, then hold the position "
                   "or deactivate (valve null); then release the claim (default deactivate)")


def build_parser() -> argparse.ArgumentParser:
    from ehss_rt.host.exits import exit_epilog

    fmt = argparse.RawDescriptionHelpFormatter
    p = argparse.ArgumentParser(prog="ehss-host", description=__doc__.splitlines()[0],
                                epilog=exit_epilog(), formatter_class=fmt)
    p.add_argument("--version", action="version", version=__version__)
    sub = p.add_subparsers(dest="command_name", required=True)

    s = sub.add_parser("status", help="service version, state and channel health")
    add_connection_args(s)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_status)

    r = sub.add_parser("run", help="run a trajectory, record every sample, print M_e/mu/sigma",
                       epilog=exit_epilog(), formatter_class=fmt)
    add_connection_args(r)
    src = r.add_mutually_exclusive_group(required=True)
    src.add_argument("--reference", help="registry name (sim-multisine, exp-sine, ...)")
    src.add_argument("--waypoints", help="file: one column x [m] (with --rate) or t [s], x [m]")
    r.add_argument("--param", action="append", default=[],
                   help="reference NAME=VALUE (a number in the parameter's unit, or a JSON "
                   "list); a wrong name is answered with the accepted ones")
    r.add_argument("--rate", type=float, default=None, help="waypoint rate [Hz]")
    r.add_argument("--controller", default="proposed", help="the law to run it with")
    r.add_argument("--duration", type=float, required=True, help="recorded time [s]")
    r.add_argument("--approach", action="store_true",
                   help="move smoothly to the trajectory's start first (else a start farther "
                   "than the service's start_tolerance_m is refused)")
    r.add_argument("--t-start", type=float, default=0.0,
                   help="indices from this many seconds into the run (skip the start-up)")
    r.add_argument("--record", default=None,
                   help="recording file: .csv, .npz (compact), .mcap (written as it records)")
    r.add_argument("--plot", default=None, help="figure file (PNG/PDF/SVG)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_on_exit(r)
    r.set_defaults(func=cmd_run)

    rc = sub.add_parser("record", help="record the telemetry stream to MCAP until stopped")
    rc.add_argument("out", help="output .mcap (with rotation: OUT-0000.mcap, ...)")
    rc.add_argument("--seconds", type=float, default=None, help="stop after S seconds")
    rc.add_argument("--rotate-mb", type=float, default=None, help="new file every M MB")
    rc.add_argument("--rotate-s", type=float, default=None, help="new file every S seconds")
    rc.add_argument("--json", action="store_true", help="print one JSON object at the end")
    add_connection_args(rc)
    rc.set_defaults(func=cmd_record)

    bb = sub.add_parser("blackbox", help="list or plot the service's fault black-box files")
    bb.add_argument("action", choices=("list", "plot"))
    bb.add_argument("target", help="list: the [blackbox] dir; plot: one fault-*.mcap file")
    bb.add_argument("--out", default=None, help="plot: figure file (default FILE.png)")
    bb.add_argument("--json", action="store_true", help="list: print one JSON object")
    bb.set_defaults(func=cmd_blackbox)

    w = sub.add_parser("watch", help="live view of state and error")
    add_connection_args(w)
    w.add_argument("--seconds", type=float, default=0.0, help="stop after S (0: until Ctrl-C)")
    w.add_argument("--every", type=float, default=0.1, help="refresh period [s]")
    w.set_defaults(func=cmd_watch)

    st = sub.add_parser("stream", help="stream time-stamped setpoints from a file (t_s x_m)",
                        epilog=exit_epilog(), formatter_class=fmt)
    add_connection_args(st)
    st.add_argument("file", help="setpoint file: lines of t [s] and x [m]")
    st.add_argument("--approach", action="store_true",
                    help="a first point out of reach of where the axis holds (within "
                    "velocity_max) is preceded by a smooth move there, the file's times "
                    "shifted after it (else refused, saying the fix)")
    _add_on_exit(st)
    st.add_argument("--lead", type=float, default=0.2, help="send this far ahead [s]")
    st.add_argument("--controller", default=None, help="select this law first")
    st.set_defaults(func=cmd_stream)

    k = sub.add_parser("keygen", help="make CURVE keys and the allow-list")
    k.add_argument("--dir", default="keys", help="where the keys and allowed/ go")
    k.add_argument("--client", default="client", help="name of this host's key pair")
    k.add_argument("--force", action="store_true", help="replace existing keys")
    k.add_argument("--json", action="store_true", help="print the key paths as JSON")
    k.set_defaults(func=cmd_keygen)

    con = sub.add_parser("console", help="the operator's web page: live plots and controls "
                         "(needs the 'console' extra)")
    add_connection_args(con)
    con.add_argument("--host", default="127.0.0.1",
                     help="address to bind (default loopback; any other needs the token)")
    con.add_argument("--port", type=int, default=8080, help="HTTP port (0: any free one)")
    con.add_argument("--token", default=None,
                     help="access token (default: none on loopback, a random one elsewhere)")
    con.add_argument("--open", action="store_true", help="open the page in a browser")
    con.add_argument("--record-dir", default="console-recordings",
                     help="where the page's recordings are saved")
    con.add_argument("--window", type=float, default=10.0, help="plot window [s]")
    con.set_defaults(func=cmd_console)

    q = sub.add_parser("send", help="claim, send one request, release")
    add_connection_args(q)
    q.add_argument("type", help="request type, e.g. reset, hold, stop, deactivate, set_gains")
    q.add_argument("fields", nargs="?", default=None,
                   help='JSON map of fields, e.g. \'{"name": "pid"}\'')
    q.set_defaults(func=cmd_send)
    return p


MOVES = frozenset({"run", "stream", "send"})  # commands that may move the axis


def main(argv: list[str] | None = None) -> int:
    import contextlib

    from ehss_rt.host import exits

    args = build_parser().parse_args(argv)
    guard = exits.signals_raise() if args.command_name in MOVES else contextlib.nullcontext()
    try:
        with guard:
            return int(args.func(args) or 0)
    except ChannelError as exc:
        _err(f"{exc.code}: {exc.message}")
        return exits.status_of(exc)
    except exits.Interrupted as exc:
        _err(f"interrupted by {exc}")
        return exc.status
    except KeyboardInterrupt:
        _err("interrupted by SIGINT")
        return exits.INTERRUPTED
    except Exception as exc:
        from ehss_rt.config import ConfigError

        if isinstance(exc, ConfigError | OSError | ValueError):
            _err(str(exc))
            return exits.REFUSED
        raise


if __name__ == "__main__":
    sys.exit(main())
