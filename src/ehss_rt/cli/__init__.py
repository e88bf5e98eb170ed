"""`ehss-rt`: a real-time position controller for electro-hydraulic servo axes.

This package only parses arguments and calls: each subcommand's module registers
itself with `add_parser(subparsers)` and runs through the function it sets as `func`;
the work is in the core (ehss_rt.service, ehss_sim.study, ehss_rt.bench, ...).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ehss_rt import __version__
from ehss_rt.cli.lazy import LazyParser

DESCRIPTION = (
    "A real-time position controller for electro-hydraulic servo axes (RBF-NN adaptive "
    "backstepping with DSC, and PID/DSC/NN baselines). Develop against the simulated rig, "
    "then point the same service at a CAN valve by changing the config file."
)

# Each module defines add_parser(subparsers) -> None.
COMMAND_MODULES = ("study", "robustness", "gain_bounds", "serve", "identify", "bench", "emulator",
                   "demo", "config", "commission")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ehss-rt", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=__version__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=LazyParser)
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(f"ehss_rt.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"ehss_rt.cli.{name}":
                continue  # not written yet
            raise
        mod.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)  # --help and bad arguments exit here
    from ehss_rt.config import ConfigError

    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"ehss-rt: config error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
