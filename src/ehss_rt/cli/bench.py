"""`ehss-rt bench {loop,can,channel,controllers}`: the arguments; the benchmarks
themselves live in the ehss_rt.bench package (one module per kind, each with
``add_arguments(parser)`` and ``run(args) -> int``). They print JSON and are never
asserted in tests.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable

KINDS = {
    "loop": "1 kHz loop with the proposed controller on the real-time simulated rig",
    "can": "service and CAN rig emulator over udp_multicast in a private netns",
    "channel": "loop lateness under host-link traffic and a flood of malformed messages",
    "controllers": "arithmetic cost of one period per controller and of the estimator",
    # the reliability campaign
    "faults": "fault matrix: each fault through a real seam while tracking; periods to safe",
    "plausibility": "frozen-sensor check over the compare suite: false trips and margin",
    "fuzz": "host link under N fuzzed requests while tracking: replies, rig, lateness, RSS",
    "soak": "service + CAN emulator + recorder + commander for M minutes in a private netns",
    "recording": "crash-safe MCAP recording: write cost and memory of a long recording",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="measure the loop, the CAN link, the host link or the controllers (JSON)",
        description="Benchmarks that print one JSON object each (--json: only that). "
        "Run them on the machine the rig will use; a shared machine varies between "
        "minutes, so compare figures from one run.",
    )
    kinds = p.add_subparsers(dest="kind", required=True)
    for kind, help_text in KINDS.items():
        kinds.add_parser(kind, help=help_text, description=help_text, fill=_filler(kind))


def _filler(kind: str) -> Callable[[argparse.ArgumentParser], None]:
    """The arguments of `bench kind`: its module is imported when that kind is parsed."""

    def fill(kp: argparse.ArgumentParser) -> None:
        mod = importlib.import_module(f"ehss_rt.bench.{kind}")
        kp.add_argument("--seconds", type=float, default=10.0, help="measured duration")
        kp.add_argument("--config", default=None, help="TOML config (default: built-in)")
        kp.add_argument("--json", action="store_true", help="print only the JSON object")
        mod.add_arguments(kp)
        kp.set_defaults(func=mod.run)

    return fill
