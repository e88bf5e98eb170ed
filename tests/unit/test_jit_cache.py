"""The compiled kernels' cache is keyed by every jitted module's source (ehss_rt.jit):
numba checks a cached function against its own file only, so without the key a cached
`batch.trajectory_loop` would go on calling an old kernel after kernels.py changed."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import ehss_sim
import pytest

import ehss_rt
from ehss_rt import jit

VERSIONS = "numba 0.0; python (3, 11, 0)"


def _copies(tmp: Path) -> list[Path]:
    """The real jitted sources, copied to tmp (so one can be edited)."""
    out = []
    for i, f in enumerate(jit.jitted_sources()):
        d = tmp / str(i)
        d.mkdir()
        out.append(Path(shutil.copy(f, d / f.name)))
    return out


def test_every_jitted_source_is_found() -> None:
    assert len(jit.jitted_sources()) == len(jit.JITTED)


def test_a_changed_kernel_source_gives_a_new_cache_directory(tmp_path: Path) -> None:
    src = _copies(tmp_path)
    base = tmp_path / "cache"
    before = jit.cache_dir(src, base, VERSIONS)
    assert before == jit.cache_dir(src, base, VERSIONS)  # same sources: same directory
    assert before.parent == base and re.fullmatch(r"src-[0-9a-f]{16}", before.name)
    kernels = next(f for f in src if f.name == "kernels.py")
    kernels.write_text(kernels.read_text() + "\n# an edit of a callee only\n")
    after = jit.cache_dir(src, base, VERSIONS)
    assert after != before and after.parent == base
    # another numba or Python gets its own directory too
    assert jit.cache_dir(src, base, "numba 9.9; python (3, 12, 0)") != after


def test_a_keyed_base_is_not_nested(tmp_path: Path) -> None:
    """A child process inherits NUMBA_CACHE_DIR = base/src-...: it keys from base again."""
    src = _copies(tmp_path)
    keyed = jit.cache_dir(src, tmp_path, VERSIONS)
    assert jit.cache_dir(src, keyed, VERSIONS) == keyed


def test_the_list_names_every_module_that_jits() -> None:
    found = set()
    for pkg in (ehss_rt, ehss_sim):
        root = Path(pkg.__file__).parent
        for f in root.rglob("*.py"):
            if re.search(r"^@njit\(", f.read_text(encoding="utf-8"), re.M):
                found.add(f"{root.name}/{f.relative_to(root).as_posix()}")
    assert found <= set(jit.JITTED), found - set(jit.JITTED)


@pytest.mark.slow
def test_a_process_compiles_into_the_keyed_directory(tmp_path: Path) -> None:
    """In a fresh interpreter given NUMBA_CACHE_DIR=base: numba's config names
    base/src-<key of the installed sources>, and a jitted function's cache files land
    there (a one-line function: no kernel is compiled)."""
    mod = tmp_path / "tiny_kernel.py"
    mod.write_text("from ehss_rt.jit import njit\n\n\n@njit('f8(f8)')\n"
                   "def twice(x):\n    return 2.0 * x\n")
    base = tmp_path / "cache"
    probe = ("import os, sys\nsys.path.insert(0, sys.argv[1])\nimport tiny_kernel, numba\n"
             "assert tiny_kernel.twice(2.0) == 4.0\n"
             "print(os.environ['NUMBA_CACHE_DIR'])\nprint(numba.config.CACHE_DIR)")
    env = {k: v for k, v in os.environ.items() if k != "EHSS_RT_NO_JIT"}
    env["NUMBA_CACHE_DIR"] = str(base)
    out = subprocess.run([sys.executable, "-c", probe, str(tmp_path)], capture_output=True,
                         text=True, env=env, timeout=120, check=True)
    env_dir, numba_dir = out.stdout.split()
    versions = f"numba {jit.importlib.metadata.version('numba')}; python {sys.version_info[:3]}"
    assert env_dir == numba_dir == str(jit.cache_dir(jit.jitted_sources(), base, versions))
    assert list(Path(env_dir).rglob("tiny_kernel.twice-*.nbi")), list(base.rglob("*"))
