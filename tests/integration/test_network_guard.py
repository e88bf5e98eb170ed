"""No unauthenticated exposure: `ehss-rt serve` as a real process refuses a
non-loopback bind without CURVE, and a secret key readable by others, naming it; with
``allow_insecure_network = true`` it starts and says so in the banner, `hello` and
health. The allowed insecure bind runs inside a private network namespace that has only
``lo``, so the wildcard address bound there reaches no network."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import zmq
from ehss_drivers.netns import PrivateNetns

from ehss_rt.channel.client import Client
from ehss_rt.channel.guard import ExposureError, check_secret_key, is_loopback
from ehss_rt.host.keys import keygen
from ehss_rt.procs import EHSS_RT


def _serve(cfg: Path, *argv: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([*EHSS_RT, "serve", "--config", str(cfg), "--duration", "0.5",
                           *argv], capture_output=True, text=True, timeout=timeout)


def test_loopback_addresses_are_told_apart() -> None:
    for bind in ("tcp://127.0.0.1", "tcp://127.3.2.1", "tcp://localhost", "tcp://[::1]",
                 "ipc:///tmp/x", "inproc://x"):
        assert is_loopback(bind), bind
    for bind in ("tcp://0.0.0.0", "tcp://*", "tcp://eth0", "tcp://192.168.1.5",
                 "tcp://[::]", "tcp://rig.example"):
        assert not is_loopback(bind), bind


@pytest.mark.slow
def test_serve_refuses_a_network_bind_without_curve(tmp_path: Path) -> None:
    cfg = tmp_path / "open.toml"
    cfg.write_text('[channel]\nbind = "tcp://0.0.0.0"\ncommand_port = 0\ntelemetry_port = 0\n')
    r = _serve(cfg)
    assert r.returncode == 3, r.stderr
    assert "channel.bind: 'tcp://0.0.0.0' is not a loopback address" in r.stderr
    assert "allow_insecure_network" in r.stderr


@pytest.mark.slow
def test_serve_refuses_a_server_secret_readable_by_others(tmp_path: Path) -> None:
    keys = keygen(tmp_path / "keys")
    secret = Path(keys["server_secret"])
    secret.chmod(0o644)
    cfg = tmp_path / "curve.toml"
    cfg.write_text(
        f'[channel]\ncurve = true\ncurve_server_secret = "{secret}"\n'
        f'curve_allow_dir = "{Path(keys["allowed"]).parent}"\n'
        "command_port = 0\ntelemetry_port = 0\n"
    )
    r = _serve(cfg)
    assert r.returncode == 3, r.stderr
    assert f"{secret}: secret key is accessible by others (mode 0644)" in r.stderr
    secret.chmod(0o600)  # the same file with owner-only permissions is accepted
    r = _serve(cfg, "--json")
    assert r.returncode == 0, r.stderr
    assert "host link: commands tcp://127.0.0.1:" in r.stderr


def test_client_refuses_its_own_secret_readable_by_others(tmp_path: Path) -> None:
    keys = keygen(tmp_path / "keys")
    Path(keys["client_secret"]).chmod(0o640)
    with pytest.raises(ExposureError, match=r"client\.key_secret: secret key is accessible"):
        Client("tcp://127.0.0.1:1", server_key=keys["server_public"],
               client_secret=keys["client_secret"])
    Path(keys["client_secret"]).chmod(0o600)
    check_secret_key(keys["client_secret"])  # accepted, no exception
    assert zmq.has("curve")


_PROBE = textwrap.dedent("""
    import json, sys
    from ehss_rt.channel.client import Client
    from ehss_rt.channel.server import ChannelServer
    from ehss_rt.config import config_from_dict
    from ehss_rt.service import Service
    cfg = config_from_dict({"channel": {"bind": "tcp://0.0.0.0", "command_port": 0,
                                        "telemetry_port": 0, "allow_insecure_network": True}})
    svc = Service(cfg); svc.start()
    srv = ChannelServer(svc, cfg.channel); srv.start()
    port = srv.command_endpoint.rsplit(":", 1)[1]
    with Client(f"tcp://127.0.0.1:{port}", timeout=5.0) as c:
        hello = c.hello()
    print(json.dumps({"hello": hello["insecure_network"],
                      "health": srv.health()["channel"]["insecure_network"]}))
    srv.stop(); svc.stop()
""")


@pytest.mark.netns
def test_allowed_insecure_bind_says_so_everywhere(netns: PrivateNetns, tmp_path: Path) -> None:
    cfg = tmp_path / "insecure.toml"
    cfg.write_text('[channel]\nbind = "tcp://0.0.0.0"\ncommand_port = 0\ntelemetry_port = 0\n'
                   "allow_insecure_network = true\n")
    r = subprocess.run(netns.cmd([*EHSS_RT, "serve", "--config", str(cfg), "--duration",
                                  "0.5", "--json"]), capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "INSECURE: host link on tcp://0.0.0.0 without CURVE" in r.stderr
    r = subprocess.run(netns.cmd([sys.executable, "-c", _PROBE]), capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["hello"].startswith("INSECURE")
    assert out["health"] == out["hello"]
