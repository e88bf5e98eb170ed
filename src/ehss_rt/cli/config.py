"""`ehss-rt config check FILE`: its arguments; the check is ehss_rt.configcheck."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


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
    c.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    from ehss_rt.config import load_config, read_toml
    from ehss_rt.configcheck import check
    from ehss_rt.controllers.tuned import merge_fragment

    path = Path(args.file)
    cfg = load_config(path)  # a ConfigError here: exit 2 with the key (cli.main)
    rep = check(cfg, merge_fragment(read_toml(path), path))
    if not args.quiet:
        print(rep.text, end="")
    n = len(rep.defaults)
    if rep.missing:
        print(f"ehss-rt config check: {path}: valid, but {len(rep.missing)} REQUIRED key(s) "
              f"left at the simulator's defaults: {', '.join(rep.missing)}",
              file=sys.stderr)  # fmt: skip
        return 1
    print(f"ehss-rt config check: {path}: valid; {n} value(s) from defaults", file=sys.stderr)
    return 0
