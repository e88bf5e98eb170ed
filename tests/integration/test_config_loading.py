"""`--config` files that cannot be used are refused with one line naming the file and
what is wrong (never a traceback), by `ehss-rt serve` and `ehss-host` alike; a config
without a [rig] section says, on start, in the status and in health, that it runs the
simulator."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from ehss_rt.apps.demo import ServeProcess, _python_cmd
from ehss_rt.channel.client import Client

pytestmark = pytest.mark.slow


def _bad(tmp: Path, kind: str) -> tuple[Path, str]:
    if kind == "directory":
        d = tmp / "conf.d"
        d.mkdir()
        return d, "is a directory"
    if kind == "non-utf8":
        f = tmp / "latin1.toml"
        f.write_bytes("# Düse\n[loop]\n".encode("latin-1"))
        return f, "not UTF-8 text (byte 0xfc on line 1)"
    if kind == "empty":
        f = tmp / "empty.toml"
        f.write_text("# nothing here\n")
        return f, "empty (no keys, no sections)"
    if kind == "unreadable":
        # /proc/self/mem opens but reading its first page fails (EIO), even as root
        return Path("/proc/self/mem"), "cannot be read"
    if kind == "missing":
        return tmp / "nope.toml", "no such file"
    raise AssertionError(kind)


KINDS = ("directory", "non-utf8", "empty", "unreadable", "missing")


@pytest.mark.parametrize("kind", KINDS)
def test_serve_refuses_a_bad_config_file_in_one_line(tmp_path: Path, kind: str) -> None:
    path, words = _bad(tmp_path, kind)
    r = subprocess.run([*_python_cmd("ehss_rt.cli:main"), "serve", "--config", str(path),
                        "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert str(path) in r.stderr and words in r.stderr, r.stderr


@pytest.mark.parametrize("kind", KINDS)
def test_host_refuses_a_bad_config_file_in_one_line(tmp_path: Path, kind: str) -> None:
    path, words = _bad(tmp_path, kind)
    r = subprocess.run([*_python_cmd("ehss_rt.host.cli:main"), "status", "--config",
                        str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and words in r.stderr, r.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a mode-000 file: the EIO case "
                    "(/proc/self/mem) covers an unreadable file instead")
def test_a_mode_000_file_is_not_readable(tmp_path: Path) -> None:
    f = tmp_path / "secret.toml"
    f.write_text("[loop]\n")
    f.chmod(0)
    r = subprocess.run([*_python_cmd("ehss_rt.cli:main"), "serve", "--config", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "not readable (permission denied)" in r.stderr


def test_no_rig_section_says_it_runs_the_simulator(tmp_path: Path) -> None:
    cfg = tmp_path / "norig.toml"
    cfg.write_text("[loop]\nmax_consecutive_overruns = 100000\n"
                   "[channel]\ncommand_port = 0\ntelemetry_port = 0\n")
    with ServeProcess(cfg, tmp_path / "serve.log") as proc:
        with Client(proc.command, timeout=5.0) as c:
            st, health = c.status(), c.health()
        proc.stop()
    log = (tmp_path / "serve.log").read_text()
    assert "SIMULATOR: no [rig] section in the config: running the simulated rig" in log
    assert st["rig"] == {"backend": "sim", "simulated": True, "rig_section": False,
                         "note": "no [rig] section in the config: running the simulated rig"}
    assert health["rig_source"] == st["rig"]


def test_an_explicit_sim_rig_has_no_note(tmp_path: Path) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text('[rig]\nbackend = "sim"\n[loop]\nmax_consecutive_overruns = 100000\n'
                   "[channel]\ncommand_port = 0\ntelemetry_port = 0\n")
    with ServeProcess(cfg, tmp_path / "serve.log") as proc:
        with Client(proc.command, timeout=5.0) as c:
            st = c.status()
        proc.stop()
    assert st["rig"] == {"backend": "sim", "simulated": True, "rig_section": True}
    assert "SIMULATOR" not in (tmp_path / "serve.log").read_text()
