"""`njit`: numba's compiler when it is importable, plain Python otherwise, one source.

The per-step maths of the RBF laws (controllers/kernels.py) are written once as
functions on flat float64 arrays. With numba they are compiled ahead of the first call
(explicit signatures: nothing is compiled inside the 1 kHz loop) and cached on disk
(`cache=True`, so later processes and worker pools load them in ~0.1 s). Without numba,
or with ``EHSS_RT_NO_JIT=1`` (parity tests, debugging), the very same functions run as
Python: identical results to rounding, only slower. `COMPILED` says which one is live.
The cache is keyed by every jitted module's source (`JITTED`): numba invalidates a cached
function by its own file only, so a cached kernel that calls another one
(batch.trajectory_loop calls the law, estimator and plant kernels) would keep the old
callee after an edit of kernels.py. Before numba is imported, NUMBA_CACHE_DIR is set to
``<base>/src-<hash of those sources, numba's and Python's versions>``: an edited kernel
gets a new directory, so everything that inlines it compiles again. `<base>` is the
NUMBA_CACHE_DIR the process was given (a rig's unit sets one) or ~/.cache/ehss-rt/numba.
Every jitted function keeps its Python original as ``.py_func`` (numba's own attribute,
set here too for the fallback), which is what the parity tests run against.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import os
import re
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

# Every module that defines a jitted function (tests/unit/test_jit_cache.py checks the list)
JITTED = ("ehss_rt/jit.py", "ehss_rt/controllers/kernels.py", "ehss_rt/estimator.py",
          "ehss_sim/plant.py", "ehss_sim/batch.py", "ehss_rt/ident/model_sim.py")
_KEYED = re.compile(r"src-[0-9a-f]{16}")


def jitted_sources() -> list[Path]:
    """The files of JITTED, found without importing them (ehss_sim may be absent)."""
    out = []
    for rel in JITTED:
        pkg, _, rest = rel.partition("/")
        spec = importlib.util.find_spec(pkg)
        for root in (spec.submodule_search_locations or []) if spec else []:
            f = Path(root) / rest
            if f.is_file():
                out.append(f)
                break
    return out


def cache_dir(sources: Iterable[Path], base: str | Path, versions: str) -> Path:
    """``base/src-<16 hex>``: one directory per content of `sources` (and `versions`). A
    `base` that is already such a directory (a child process inherits its parent's
    NUMBA_CACHE_DIR) is replaced, not nested."""
    h = hashlib.sha256(versions.encode())
    for f in sources:
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    b = Path(base)
    if _KEYED.fullmatch(b.name):
        b = b.parent
    return b / f"src-{h.hexdigest()[:16]}"


def _key_the_cache() -> None:
    """Point NUMBA_CACHE_DIR at the directory of these sources (module docstring)."""
    base = os.environ.get("NUMBA_CACHE_DIR") or (
        Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ehss-rt" / "numba")
    try:
        numba_version = importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:
        return
    versions = f"numba {numba_version}; python {sys.version_info[:3]}"
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir(jitted_sources(), base, versions))
    if "numba" in sys.modules:  # imported before us: its config read the old value
        sys.modules["numba"].config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_numba: Any
try:
    if os.environ.get("EHSS_RT_NO_JIT"):
        raise ImportError("EHSS_RT_NO_JIT set")
    _key_the_cache()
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
