"""`ehss-rt config check FILE`: its arguments; the run is
ehss_rt.apps.config_check.run."""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "config",
        help="check a config file and print the effective config",
        description="Configuration tools. `config check FILE` validates FILE (the same "
        "loader as serve, with its tuned-gains fragment), prints the effective config with "
        "every value the file does not set marked '# default', and on a real rig marks the "
        "keys that describe the machine and are still at the simulator's defaults REQUIRED. "
        "Exit 0: valid and complete; 1: valid, REQUIRED keys left at their defaults; 2: "
        "not valid (the key is named).",
    )
    csub = p.add_subparsers(dest="config_command", required=True)
    c = csub.add_parser("check", help="validate FILE, print the effective config")
    c.add_argument("file", help="the TOML config")
    c.add_argument("--quiet", action="store_true", help="print only the verdict")
    c.set_defaults(func=runner("ehss_rt.apps.config_check", "run"))
