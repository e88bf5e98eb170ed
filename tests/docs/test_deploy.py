"""The systemd unit and its install steps (deploy/README.md) agree: the paths, the user,
the compiled laws' cache and the configs the steps copy. A unit whose ExecStart names a
venv the steps never make, or a step that copies a config that does not load, fails."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "deploy" / "ehss-rt.service"
STEPS = ROOT / "deploy" / "README.md"


def _unit() -> dict[str, list[str]]:
    keys: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", "[")) and "=" in line:
            k, v = line.split("=", 1)
            keys.setdefault(k, []).append(v)
    return keys


def test_the_steps_make_what_the_unit_runs():
    unit, steps = _unit(), STEPS.read_text()
    exe, *args = shlex.split(unit["ExecStart"][0])
    venv = exe.split("/bin/")[0]
    assert exe.endswith("/bin/ehss-rt") and args[:1] == ["serve"]
    assert f"python3 -m venv {venv}" in steps, "the steps must make the venv ExecStart runs"
    assert f"{venv}/bin/pip install" in steps
    config = args[args.index("--config") + 1]
    assert config == "/etc/ehss-rt/rig.toml" and f" {config}" in steps
    user = unit["User"][0]
    assert re.search(rf"useradd .*\b{user}\b", steps), "the steps must create the unit's user"


def test_the_compiled_laws_cache_is_writable_to_the_service():
    unit = _unit()
    env = dict(e.split("=", 1) for v in unit["Environment"] for e in shlex.split(v))
    cache = env["NUMBA_CACHE_DIR"]
    assert cache.startswith(f"/var/cache/{unit['CacheDirectory'][0]}/"), \
        "NUMBA_CACHE_DIR must lie in the unit's CacheDirectory (ProtectSystem=strict)"
    assert unit["ProtectSystem"] == ["strict"]
    assert f"NUMBA_CACHE_DIR={cache}" in STEPS.read_text()


def test_the_unit_grants_the_real_time_limits_and_nothing_else():
    unit = _unit()
    assert unit["LimitRTPRIO"] and int(unit["LimitRTPRIO"][0]) >= 50  # [loop] sched_fifo = 50
    assert unit["LimitMEMLOCK"] == ["infinity"]  # [loop] mlockall = true
    assert unit["CapabilityBoundingSet"] == [""]
    assert unit["NoNewPrivileges"] == ["true"]
    assert unit["WorkingDirectory"][0] == f"/var/lib/{unit['StateDirectory'][0]}"


@pytest.mark.parametrize("name", sorted(set(re.findall(r"deploy/([\w.-]+\.toml)",
                                                       STEPS.read_text()))))
def test_every_config_the_steps_copy_loads(name):
    from ehss_rt.config import load_config

    load_config(ROOT / "deploy" / name)  # raises ConfigError naming the key otherwise
