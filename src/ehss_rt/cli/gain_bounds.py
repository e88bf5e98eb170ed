"""`ehss-rt gain-bounds`: the gains' stability bounds, measured (ehss_rt.apps.gain_bounds).

    ehss-rt gain-bounds --jobs 2 --out src/ehss_rt/data/gain_bounds.json   # the package's
    ehss-rt gain-bounds --laws pid --check     # does the package hold what this measures?
    ehss-rt gain-bounds --pairs 200 --json     # plus random gain vectors inside the box
"""

from __future__ import annotations

import argparse

from ehss_rt.cli.lazy import runner


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gain-bounds", help="measure the gains' stability bounds")
    p.add_argument("--laws", default=None, help="comma list of pid, dsc, nn, proposed")
    p.add_argument("--jobs", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--pairs", type=int, default=0,
                   help="also draw N random gain vectors per law inside the measured box")
    p.add_argument("--out", default=None, help="write the JSON here")
    p.add_argument("--json", action="store_true", help="print the JSON (else a table)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 unless the package's data/gain_bounds.json holds these bounds")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=runner("ehss_rt.apps.gain_bounds", "run"))
