"""`ehss-rt simulate | compare | tune`: their arguments; the runs are in ehss_rt.apps.study.

    ehss-rt simulate --controller proposed --reference sim-multisine [--scenario uncertain]
    ehss-rt compare --suite all --json --out out/compare
    ehss-rt tune --jobs 2
"""

from __future__ import annotations

import argparse
import math

from ehss_rt.cli.lazy import runner


def _positive(text: str) -> float:
    v = float(text)
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v



def add_parser(sub: argparse._SubParsersAction) -> None:
    sub.add_parser(
        "simulate",
        help="one closed-loop run on the simulated plant",
        description="One closed-loop run of a controller on the simulated plant, with the "
        "service's own period and start-up; prints the tracking indices (M_e, mu, sigma), "
        "optionally a CSV trace and a figure.",
        fill=_simulate_args,
    )
    sub.add_parser(
        "compare",
        help="the paper's Table 1/2 comparison (both scenarios)",
        description="Every controller on every reference of a suite in the nominal and the "
        "uncertain scenario (the paper's Tables 1-2); prints the indices as a table or "
        "JSON and writes the figures.",
        fill=_compare_args,
    )
    p = sub.add_parser(
        "tune",
        help="search PID and DSC gains on the SIL model",
        description="Search the baselines' gains (PID, DSC) on the simulated plant with the "
        "same effort budget and write them as a [controller.tuned] TOML fragment beside "
        "--config (the file its [controller] tuned_gains names, else STEM.tuned.toml), "
        "which serve reads for the -tuned controllers. The package's stored gains are "
        "never written.",
    )
    _tune_args(p)


def _simulate_args(p: argparse.ArgumentParser) -> None:
    # the choices come from the study and the core (imported when `simulate` is parsed)
    from ehss_sim.study import CONTROLLERS, EXTRA_CONTROLLERS

    from ehss_rt.reference import REFERENCE_NAMES
    from ehss_rt.scenario import SCENARIO_NAMES

    p.add_argument("--controller", choices=(*CONTROLLERS, *EXTRA_CONTROLLERS),
                   default="proposed")
    p.add_argument(
        "--reference",
        choices=REFERENCE_NAMES[:-1],
        default=None,
        help="paper/generic reference (default: the config's [reference])",
    )
    p.add_argument("--duration", type=_positive, default=None, help="seconds (default per signal)")
    p.add_argument("--scenario", choices=SCENARIO_NAMES, default="nominal")
    p.add_argument("--config", default=None, help="TOML laid over the scenario preset")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed offset")
    p.add_argument("--t-start", type=float, default=None,
                   help="start of the index window [s] (default: as compare)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--csv", default=None, help="write the time series here")
    p.add_argument("--plot", default=None, help="write a PNG (tracking, error, u) here")
    p.set_defaults(func=runner("ehss_rt.apps.study", "run_simulate"))


def _compare_args(p: argparse.ArgumentParser) -> None:
    from ehss_sim.study import SUITES

    p.add_argument("--suite", choices=tuple(SUITES), default="sim")
    p.add_argument("--config", default=None, help="TOML laid over both scenario presets")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="directory for PNG figures and compare.json")
    p.add_argument(
        "--duration",
        type=_positive,
        default=None,
        help="seconds per run for every signal (default: per signal, see docs)",
    )
    p.add_argument("--controllers", default=None, help="comma list (default: all six)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    p.set_defaults(func=runner("ehss_rt.apps.study", "run_compare"))


def _tune_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controllers", default="pid,dsc", help="comma list of pid, dsc")
    p.add_argument("--config", default=None, help="TOML laid over both scenario presets")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: CPUs)")
    p.add_argument(
        "--executor",
        default=None,
        help="module:callable(jobs) returning a concurrent.futures-style executor",
    )
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="a Dask scheduler, e.g. tcp://10.0.0.5:8786 (extra: dask)")
    p.add_argument("--robust", type=int, default=0, metavar="N",
                   help="tune on N plants drawn from the robustness box (default: scenarios)")
    p.add_argument("--box", default=None, help="robustness box TOML for --robust")
    p.add_argument("--robust-seed", type=int, default=1,
                   help="seed of the --robust plants (default 1; robustness judges on 0)")
    p.add_argument("--n-init", type=int, default=47, help="random initial candidates")
    p.add_argument("--rounds", type=int, default=6, help="refinement rounds")
    p.add_argument("--batch", type=int, default=12, help="candidates per round")
    p.add_argument("--seed", type=int, default=0, help="search seed")
    p.add_argument(
        "--duration-scale",
        type=_positive,
        default=1.0,
        help="scale the tuning runs' durations (smoke tests)",
    )
    p.add_argument(
        "--out", default=None, help="the fragment (TOML; default: beside --config, else "
        "./tuned.toml), or a .json file for the whole search record"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=runner("ehss_rt.apps.study", "run_tune"))
