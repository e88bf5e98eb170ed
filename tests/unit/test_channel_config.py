"""`[channel]` keys: a key the host link no longer has is refused like any unknown key."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ehss_rt.config import ConfigError, load_config


def test_the_removed_request_process_key_is_an_unknown_key(tmp_path: Path) -> None:
    """Requests are served by a thread of the service, and only there: an old config that
    still asks for a request process fails at load, naming the key, as any typo does."""
    cfg = tmp_path / "old.toml"
    cfg.write_text("[channel]\ncommand_port = 0\nrequest_process = true\n")
    with pytest.raises(ConfigError) as info:
        load_config(cfg)
    assert "channel.request_process" in str(info.value)
    assert "Extra inputs are not permitted" in str(info.value)


def test_the_cli_refuses_it_with_status_2(tmp_path: Path) -> None:
    cfg = tmp_path / "old.toml"
    cfg.write_text("[channel]\nrequest_process = false\n")
    out = subprocess.run([str(Path(sys.executable).with_name("ehss-rt")), "config", "check",
                          str(cfg)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    assert "channel.request_process" in out.stderr
