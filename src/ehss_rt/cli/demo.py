"""`ehss-rt demo`: its arguments; the run is ehss_rt.apps.demo.run."""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the main job: service + host app + offline comparison",
        description="Start the service on the simulated rig, drive a recorded run through "
        "the host link as a user would, and compare it with the offline runner; writes a "
        "recording, a figure and the logs.",
    )
    p.add_argument("--out", default="out/demo", help="directory for recording, figure, logs")
    p.add_argument("--duration", type=float, default=10.0, help="recorded run time [s]")
    p.add_argument("--config", default=None,
                   help="service TOML (default: deploy/sim.toml if present, else built-in)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(func=runner("ehss_rt.apps.demo", "run"))
