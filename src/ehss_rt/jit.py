"""`njit`: numba's compiler when it is importable, plain Python otherwise, one source.

The per-step maths of the RBF laws (controllers/kernels.py) are written once as
functions on flat float64 arrays. With numba they are compiled ahead of the first call
(explicit signatures: nothing is compiled inside the 1 kHz loop) and cached on disk
(`cache=True`, so later processes and worker pools load them in ~0.1 s). Without numba,
or with ``EHSS_RT_NO_JIT=1`` (parity tests, debugging), the very same functions run as
Python: identical results to rounding, only slower. `COMPILED` says which one is live.
Caveat (numba's cache): a cached kernel that calls another one (batch.trajectory_loop
calls the law, estimator and plant kernels) is not recompiled when only the callee's
source changes; after editing a kernel in a development tree, delete the *.nbi/*.nbc
files under __pycache__ (an installed upgrade rewrites every file, so it recompiles).
Every jitted function keeps its Python original as ``.py_func`` (numba's own attribute,
set here too for the fallback), which is what the parity tests run against.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

_numba: Any
try:
    if os.environ.get("EHSS_RT_NO_JIT"):
        raise ImportError("EHSS_RT_NO_JIT set")
    import numba as _numba
except ImportError:
    _numba = None

COMPILED = _numba is not None


def njit(signature: str) -> Callable[[Callable[..., Any]], Any]:
    """Compile `fn` for `signature` (numba nopython, cached), or return it unchanged."""

    def wrap(fn: Callable[..., Any]) -> Any:
        if _numba is None:
            fn.py_func = fn  # type: ignore[attr-defined]  # numba's attribute on a plain function
            return fn
        # the GIL is kept (no nogil): releasing it inside the loop's period would hand the
        # interpreter to other threads mid-period (measured: a lock-step service then
        # applied a controller switch ~40 periods late)
        return _numba.njit(signature, cache=True, error_model="numpy")(fn)

    return wrap
