"""`ehss-rt bench {loop,can,channel}`: benchmarks that print JSON (never asserted in tests).

Each kind lives in its own module ``ehss_rt.cli.bench_<kind>`` with
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib

KINDS = {
    "loop": "1 kHz loop with the proposed controller on the real-time simulated rig",
    "can": "service and CAN rig emulator over udp_multicast in a private netns",
    "channel": "loop lateness under host-link traffic and a flood of malformed messages",
    "controllers": "arithmetic cost of one period per controller and of the estimator",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks printing JSON")
    kinds = p.add_subparsers(dest="kind", required=True)
    for kind, help_text in KINDS.items():
        try:
            mod = importlib.import_module(f"ehss_rt.cli.bench_{kind}")
        except ModuleNotFoundError as exc:
            if exc.name == f"ehss_rt.cli.bench_{kind}":
                continue  # not written yet
            raise
        kp = kinds.add_parser(kind, help=help_text)
        kp.add_argument("--seconds", type=float, default=10.0, help="measured duration")
        kp.add_argument("--config", default=None, help="TOML config (default: built-in)")
        kp.add_argument("--json", action="store_true", help="print only the JSON object")
        mod.add_arguments(kp)
        kp.set_defaults(func=mod.run)
