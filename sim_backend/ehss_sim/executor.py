"""The executor interface of `tune` (and `compare --jobs`): anything with
concurrent.futures.Executor's ``map``/``submit`` works.

Default: a local ProcessPoolExecutor. A cluster engine plugs in through a factory
named ``module:callable`` returning an Executor, e.g. for Dask

    # mymod.py
    def dask_executor(jobs):
        from dask.distributed import Client
        return Client().get_executor()

    ehss-rt tune --executor mymod:dask_executor

(Ray: ``ray.util.multiprocessing.Pool`` wrapped, or any object with ``map``). The work
items are plain picklable functions and dataclasses from ehss_sim.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor
from typing import Any


def load_factory(spec: str) -> Callable[[int], Any]:
    """``module:callable`` -> the callable (one clear error otherwise)."""
    mod_name, sep, attr = spec.partition(":")
    if not sep or not mod_name or not attr:
        raise ValueError(f"--executor: expected 'module:callable', got {spec!r}")
    try:
        mod = importlib.import_module(mod_name)
        return getattr(mod, attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"--executor: cannot load {spec!r}: {exc}") from None


def make_executor(jobs: int | None = None, factory: str | None = None) -> Executor | None:
    """None for jobs == 1 (run in this process), else a process pool of `jobs` workers
    (default: the CPU count), or whatever `factory(jobs)` returns."""
    if factory:
        ex = load_factory(factory)(jobs or os.cpu_count() or 1)
        if not hasattr(ex, "map"):
            raise ValueError(f"--executor: {factory!r} returned {type(ex).__name__}, no map()")
        return ex
    n = jobs or os.cpu_count() or 1
    if n <= 1:
        return None
    return ProcessPoolExecutor(max_workers=n)
