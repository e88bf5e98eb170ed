"""`ehss-rt commission check --config FILE`: its arguments; the run is
ehss_rt.apps.commission.run."""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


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
    c.set_defaults(func=runner("ehss_rt.apps.commission", "run"))
