"""Imports by need: what reads a config, validates a request or decodes telemetry loads
no control law (so no numba), and the registry's light names agree with the laws."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ehss_rt.controllers import gains
from ehss_rt.controllers.registry import REGISTRY


def test_gains_and_names_are_the_registrys() -> None:
    assert tuple(REGISTRY) == gains.NAMES
    for name, cls in REGISTRY.items():
        assert gains.GAINS[name] is cls.Gains, name
        assert gains.gains_model(name) is cls.Gains


def _loaded(code: str) -> set[str]:
    """The modules of interest in sys.modules after `code`, in a fresh interpreter."""
    probe = ("import sys\n" + code + "\n"
             "print(' '.join(m for m in ('numba', 'ehss_rt.controllers.kernels', "
             "'ehss_rt.controllers.registry', 'ehss_rt.apps', 'ehss_sim') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, env={"PATH": "/usr/bin:/bin"})
    return set(out.stdout.split())


@pytest.mark.parametrize("code", [
    "import ehss_rt.controllers.gains",
    "from ehss_rt.controllers import ControllerConfig, gains_model, NAMES",
    "import ehss_rt.config",
    "import ehss_rt.telemetry",
    "import ehss_rt.channel.server",
])
def test_light_imports_load_no_law(code: str) -> None:
    assert _loaded(code) == set()


def test_the_cli_help_loads_no_subcommand() -> None:
    """`ehss-rt --help` lists every subcommand and imports none of their code."""
    code = ("import contextlib, io\nfrom ehss_rt.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n    try:\n        main(['--help'])\n"
            "    except SystemExit:\n        pass\n"
            "assert 'ehss_rt.config' not in sys.modules")
    assert _loaded(code) == set()


def test_a_subcommand_parses_with_its_own_choices() -> None:
    """`simulate`'s choices come from the study, imported when `simulate` is parsed."""
    from ehss_rt.cli import build_parser

    args = build_parser().parse_args(["simulate", "--controller", "pid", "--scenario",
                                      "uncertain"])
    assert (args.controller, args.scenario) == ("pid", "uncertain")
    args = build_parser().parse_args(["bench", "loop", "--seconds", "2"])
    assert args.kind == "loop" and args.seconds == 2.0 and callable(args.func)


def test_make_controller_is_still_exported() -> None:
    from ehss_rt.controllers import make_controller
    from ehss_rt.controllers.registry import make_controller as direct

    assert make_controller is direct
