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

Dask is built in: ``--dask tcp://HOST:8786`` connects to a running scheduler
(`dask_executor`, needs the ``dask`` extra: ``pip install 'ehss-rt[dask]'``); every
worker must have ehss-rt installed. Shutting the executor down closes the client.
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


def dask_executor(address: str) -> Executor:
    """A concurrent.futures executor on the Dask scheduler at `address` (tasks not
    cached by key: pure=False); its shutdown() also closes the client."""
    try:
        from distributed import Client
        from distributed.cfexecutor import ClientExecutor
    except ImportError:
        raise ValueError(
            "--dask: dask.distributed is not installed (pip install 'ehss-rt[dask]')"
        ) from None

    class DaskExecutor(ClientExecutor):
        def shutdown(self, wait: bool = True, **kw: Any) -> None:
            super().shutdown(wait)
            self._client.close()

    try:
        client = Client(address, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"--dask: cannot reach the scheduler at {address!r}: {exc}") from None
    return DaskExecutor(client, pure=False)


def make_executor(
    jobs: int | None = None, factory: str | None = None, dask: str | None = None
) -> Executor | None:
    """None for jobs == 1 (run in this process), else a process pool of `jobs` workers
    (default: the CPU count), or whatever `factory(jobs)` returns, or a Dask cluster's
    executor for a scheduler address."""
    if dask:
        return dask_executor(dask)
    if factory:
        ex = load_factory(factory)(jobs or os.cpu_count() or 1)
        if not hasattr(ex, "map"):
            raise ValueError(f"--executor: {factory!r} returned {type(ex).__name__}, no map()")
        return ex
    n = jobs or os.cpu_count() or 1
    if n <= 1:
        return None
    return ProcessPoolExecutor(max_workers=n)
