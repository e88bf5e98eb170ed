"""Where the console serves the black-box list: only with the service's TOML, a set
[blackbox] dir, and a service on this machine; files only from inside that directory."""

from __future__ import annotations

from pathlib import Path

from ehss_rt.host.console.blackbox_view import BlackBoxView, local_endpoint


def toml(tmp_path: Path, channel: str, bb: str) -> str:
    p = tmp_path / "svc.toml"
    p.write_text(f"[channel]\n{channel}\n[blackbox]\n{bb}\n")
    return str(p)


def test_local_endpoints() -> None:
    assert local_endpoint("tcp://127.0.0.1:5555") and local_endpoint("tcp://[::1]:5555")
    assert local_endpoint("ipc:///tmp/ehss") and local_endpoint("tcp://localhost:1")
    assert local_endpoint("tcp://0.0.0.0:5555") and local_endpoint("tcp://*:5555")
    assert not local_endpoint("tcp://192.0.2.7:5555")  # TEST-NET-1: never this machine's


def test_served_only_for_a_local_service_with_a_blackbox_dir(tmp_path: Path) -> None:
    assert "--config" in BlackBoxView.from_config(None).why
    assert "not set" in BlackBoxView.from_config(toml(tmp_path, "", "")).why
    remote = BlackBoxView.from_config(toml(tmp_path, 'bind = "tcp://192.0.2.7"\ncurve = true',
                                           f'dir = "{tmp_path}"'))
    assert not remote.available and "not on this machine" in remote.why
    v = BlackBoxView.from_config(toml(tmp_path, "", f'dir = "{tmp_path}"'))
    assert v.available and v.rows() == []


def test_no_file_from_outside_the_directory(tmp_path: Path) -> None:
    (tmp_path / "bb").mkdir()
    (tmp_path / "fault-x.mcap").write_bytes(b"")
    v = BlackBoxView(tmp_path / "bb")
    for name in ("../fault-x.mcap", "fault-x.mcap", "secret.txt", "fault-..%2f"):
        assert v.path(name) is None
