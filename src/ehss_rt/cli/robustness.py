"""`ehss-rt robustness`: Monte Carlo over a family of true plants (ehss_sim.robustness).

    ehss-rt robustness --samples 200 --jobs 2 --out out/robustness
    ehss-rt robustness --samples 20 --references exp-sine --controllers proposed,pid-tuned
    ehss-rt robustness --samples 1000 --dask tcp://scheduler:8786 --json > study.json
    ehss-rt commissioned-vs-robust --plants 20 --seed 3 --json --out out/commissioned
"""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("robustness", help="Monte Carlo over a family of true plants")
    p.add_argument("--samples", type=int, default=200, help="plants drawn (default 200)")
    p.add_argument("--box", default=None, help="box TOML (default: the package's)")
    p.add_argument("--seed", type=int, default=0, help="draws are reproducible from it")
    p.add_argument("--references", default=None, help="comma list (default: all five)")
    p.add_argument("--controllers", default=None, help="comma list (default: all)")
    p.add_argument("--config", default=None,
                   help="TOML laid under every sampled plant (e.g. [controller.proposed] "
                   "options); the box's drawn values win")
    p.add_argument("--duration", type=float, default=None,
                   help="seconds per run for every reference (default: as compare)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1)")
    g.add_argument("--executor", default=None,
                   help="module:callable(jobs) returning a concurrent.futures executor")
    g.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="a Dask scheduler, e.g. tcp://10.0.0.5:8786 (extra: dask)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None,
                   help="directory: robustness.json, runs.json, figures, worst samples' TOML")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=runner("ehss_rt.apps.robustness", "run_robustness"))

    c = sub.add_parser(
        "commissioned-vs-robust",
        help="per plant: identify -> tune -> verify against the family-robust gains",
        description="On plants drawn from the robustness box: per plant, the simulated "
        "identification experiment (as `ehss-rt identify`), proposed-robust's search on the "
        "identified model (same objective and budget), and both gain sets verified on the "
        "true plant over the references (ehss_sim.commission_study).",
    )
    c.add_argument("--plants", type=int, default=20, help="plants drawn (default 20)")
    c.add_argument("--seed", type=int, default=3,
                   help="draws (default 3: not the tuning's 1, the selection's 2 or the "
                   "study's 0)")
    c.add_argument("--box", default=None, help="box TOML (default: the package's)")
    c.add_argument("--references", default=None, help="comma list (default: all five)")
    c.add_argument("--ident-s", type=float, default=30.0,
                   help="identification experiment [s] (default 30)")
    c.add_argument("--budget", default=None, metavar="N_INIT,ROUNDS,BATCH",
                   help="tuning budget per plant (default: proposed-robust's, 95,8,16)")
    c.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.add_argument("--out", default=None,
                   help="directory: commissioned.json, and rows.jsonl as plants are done")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.set_defaults(func=runner("ehss_rt.apps.robustness", "run_commissioned"))
