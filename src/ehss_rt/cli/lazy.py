"""What keeps `ehss-rt --help` from importing the world: a subcommand's code (its run
function, and whatever its argument choices come from) is imported only when that
subcommand is parsed or run.

- `runner("ehss_rt.apps.demo", "run")`: a `func` for ``set_defaults`` that imports its
  target on the first call;
- `LazyParser`: the parser class of every subparser; ``fill=f`` defers ``f(parser)``
  (the arguments, which may import their choices) to the first parse or help of that
  subcommand. The top-level help lists only names and help strings, so it fills none.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable, Sequence
from typing import Any

Run = Callable[[argparse.Namespace], int | None]


def runner(module: str, name: str) -> Run:
    """`module.name(args)`, imported when called."""

    def run(args: argparse.Namespace) -> int | None:
        fn: Run = getattr(importlib.import_module(module), name)
        return fn(args)

    run.__qualname__ = f"runner({module}.{name})"
    return run


class LazyParser(argparse.ArgumentParser):
    """An ArgumentParser whose arguments are added by `fill` on first use."""

    def __init__(self, *args: Any, fill: Callable[[argparse.ArgumentParser], None] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._fill = fill

    def _filled(self) -> None:
        fill, self._fill = self._fill, None
        if fill is not None:
            fill(self)

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: Any = None
    ) -> tuple[Any, list[str]]:
        self._filled()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._filled()
        return super().format_help()

    def format_usage(self) -> str:
        self._filled()
        return super().format_usage()
