"""`ehss-rt serve`: its arguments; the run is ehss_rt.apps.serve.run."""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="run the 1 kHz controller service",
        description="Run the controller service on the rig the config names (the simulated "
        "rig by default, a CAN valve with [rig] backend = \"can\") with the host link; "
        "Ctrl-C or SIGTERM stops it with the valve at null and prints the final statistics.",
        epilog="exit status: 0 stopped cleanly; 1 the loop stopped on an error; 3 the "
        "service could not start, or (with --activate) the activation was refused or the "
        "axis faulted before the end; 2 bad arguments or config.",
    )
    p.add_argument("--config", default=None, help="TOML config (default: built-in sim rig)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after S seconds (with --activate: S seconds from the "
                   "activation, after the loop has kept time for one timing window)")
    p.add_argument("--activate", action="store_true", help="activate and track [reference]")
    p.add_argument("--json", action="store_true", help="print the final statistics as JSON")
    p.add_argument("--no-channel", action="store_true", help="do not start the host link")
    p.set_defaults(func=runner("ehss_rt.apps.serve", "run"))
