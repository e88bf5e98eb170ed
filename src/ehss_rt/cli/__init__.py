"""`ehss-rt`: a real-time position controller for electro-hydraulic servo axes.

This package only declares arguments, one convention for every subcommand: its module
here defines ``add_parser(subparsers)``, which adds the subcommand and sets ``func`` to
``runner("ehss_rt.apps.<module>", "<function>")`` (cli/lazy.py), so the subcommand's code
is imported only when it runs. The work of subcommand X is in ehss_rt/apps/X.py; `bench`
is the one group: its kinds are ehss_rt/bench/<kind>.py, each with
``add_arguments(parser)`` and ``run(args)``, imported when that kind is parsed.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from ehss_rt import __version__
from ehss_rt.cli.lazy import LazyParser

# One BLAS thread unless the environment says otherwise, set before numpy is imported
# (nothing above imports it): the fit's SVDs (a 28,539 x 39 Jacobian) took 0.98 s each
# with OpenBLAS's threads on a loaded 2-core machine, 0.05 s with one; and no BLAS
# thread should spin beside the loop.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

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
        importlib.import_module(f"ehss_rt.cli.{name}").add_parser(sub)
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
