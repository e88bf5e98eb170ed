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


def _imported(code: str, prefixes: tuple[str, ...]) -> set[str]:
    """The modules starting with one of `prefixes` in sys.modules after `code`."""
    probe = (f"import sys\n{code}\n"
             f"print(' '.join(m for m in sys.modules if m.startswith({prefixes!r})))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, env={"PATH": "/usr/bin:/bin", "EHSS_RT_NO_JIT": "1"})
    return set(out.stdout.split())


def test_the_laws_reach_neither_the_service_nor_commissioning() -> None:
    """The control laws and their gains schemas are maths: importing them loads none of the
    service's modules nor the identification package (which depends on them, not the
    reverse). EHSS_RT_NO_JIT: only the import graph is under test, not numba."""
    service = ("ehss_rt.ident", "ehss_rt.supervisor", "ehss_rt.service", "ehss_rt.commands",
               "ehss_rt.channel", "ehss_rt.host", "ehss_rt.apps", "ehss_rt.cli")
    for mod in ("ehss_rt.controllers.sysid", "ehss_rt.controllers.registry",
                "ehss_rt.controllers.gains"):
        assert _imported(f"import {mod}", service) == set(), mod


@pytest.mark.parametrize("command", ["commission", "config", "gain_bounds", "serve", "demo",
                                     "identify", "emulator", "study", "robustness"])
def test_every_subcommand_runs_through_a_runner(command: str) -> None:
    """One CLI convention: a cli module declares arguments and hands its run to
    `runner(module in ehss_rt.apps, function)`; none defines a run function itself."""
    import importlib
    import inspect

    mod = importlib.import_module(f"ehss_rt.cli.{command}")
    own = [n for n, f in inspect.getmembers(mod, inspect.isfunction)
           if f.__module__ == mod.__name__ and n.startswith("run")]
    assert own == [], own
    assert "runner(\"ehss_rt.apps." in inspect.getsource(mod)
