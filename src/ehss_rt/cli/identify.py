"""`ehss-rt identify`: its arguments; the run is ehss_rt.apps.identify.run."""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="excite the rig safely, fit its model, write [nominal]",
        description="Commission a rig: run a safe identification experiment through the "
        "service on the config's rig, fit the paper's model eq. (1)-(5) with intervals and a "
        "held-out validation, and write the config with the identified [nominal]. Exit 3: "
        "refused before start (the limit is named); 4: a fault stopped it (recording kept); "
        "5: not identifiable or not converged (nothing written).",
    )
    p.add_argument("--config", default=None, help="the rig's TOML config (default: sim rig)")
    p.add_argument("--duration", type=float, default=None,
                   help="excitation length [s] (default [controller.sysid] duration_s, 30)")
    p.add_argument("--excitation", default="",
                   help="design overrides, e.g. amplitude=2,f_lo=0.5,f_hi=40,lines=24,kp=300 "
                   "(keys of [controller.sysid])")  # fmt: skip
    p.add_argument("--out", default=None,
                   help="write the identified config here: a .toml file, or a directory "
                   "(then DIR/identified.toml)")
    p.add_argument("--recording", default=None,
                   help="keep the recording here (CSV; default: next to --out)")
    p.add_argument("--from-recording", default=None,
                   help="fit a recording made before instead of running the experiment")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", default=None, help="PNG: measured vs identified model, held out")
    p.set_defaults(func=runner("ehss_rt.apps.identify", "run"))
