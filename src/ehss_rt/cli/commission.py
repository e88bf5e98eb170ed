"""`ehss-rt commission check --config FILE`: its arguments; the procedure is
ehss_rt.checks."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "commission",
        help="the checks a rig passes before its first closed loop",
        description="Commissioning tools. `commission check` runs the numbered checks: "
        "config, sensors at rest, loop timing, valve polarity, scale and null by a small "
        "bounded open-loop pulse, fault reaction; each prints PASS/FAIL, the measured "
        "values and the config line to change. It stops at the first failed step. Exit 0: "
        "every step passed (or was skipped); 1: a step failed; 2: the config is not valid.",
    )
    csub = p.add_subparsers(dest="commission_command", required=True)
    c = csub.add_parser("check", help="run the checks procedure on the config's rig")
    c.add_argument("--config", required=True, help="the rig's TOML config")
    c.add_argument("--travel-mm", type=float, default=5.0,
                   help="the pulse stops once it has moved this far; cut short at twice it "
                   "[mm] (default 5)")
    c.add_argument("--pulse-s", type=float, default=0.4,
                   help="each level of the pulse [s] (default 0.4)")
    c.add_argument("--pulse-max-v", type=float, default=3.0,
                   help="the pulse's highest level [V] (default 3)")
    c.add_argument("--timing-s", type=float, default=2.0,
                   help="loop timing window [s] (default 2)")
    c.add_argument("--json", action="store_true", help="print one JSON object at the end")
    c.set_defaults(func=run_check)


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def run_check(args: argparse.Namespace) -> int:
    from ehss_rt.checks import FAIL, Options, Step, format_step, run_checks
    from ehss_rt.config import load_config, read_toml
    from ehss_rt.controllers.tuned import merge_fragment

    path = Path(args.config)
    cfg = load_config(path)  # ConfigError: exit 2 naming the key (cli.main)
    user = merge_fragment(read_toml(path), path)
    opt = Options(travel_m=args.travel_mm * 1e-3, pulse_s=args.pulse_s, timing_s=args.timing_s,
                  u_pulse_max=args.pulse_max_v)

    def show(s: Step) -> None:
        print(format_step(s), file=sys.stderr if args.json else sys.stdout, flush=True)

    steps = run_checks(cfg, user, opt, log=show)
    for s in steps:
        if s.status == "NOT RUN":
            show(s)
    failed = [s for s in steps if s.status == FAIL]
    verdict = (f"step {failed[0].n} ({failed[0].name}) failed: fix it and run the check again"
               if failed else "every step passed: the rig may close the loop")  # fmt: skip
    if args.json:
        print(json.dumps(_clean({"config": str(path), "passed": not failed,
                                 "steps": [s.as_dict() for s in steps]})))  # fmt: skip
    print(f"ehss-rt commission check: {verdict}", file=sys.stderr)
    return 1 if failed else 0
