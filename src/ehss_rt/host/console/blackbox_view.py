"""The service's fault black-box files (``[blackbox] dir``) for the console page:
a list (name, fault code, time, size) and the files themselves to download.

Only where the console can see that directory: it takes the service's TOML (``--config``,
as for the endpoints), and serves the list only when that service is on this machine (its
bind address is one of this machine's) and the directory exists. Elsewhere the page says the
black box is not available here, rather than listing some other machine's directory.
"""

from __future__ import annotations

import datetime
import socket
from pathlib import Path
from typing import Any

from ehss_rt.blackbox import PREFIX, list_file
from ehss_rt.host.console.server import is_loopback


def local_endpoint(endpoint: str) -> bool:
    """True for a service bind address on this machine: ipc/inproc, loopback, the wildcard,
    or an address of one of this machine's interfaces (one may bind a socket to it)."""
    scheme, _, rest = endpoint.partition("://")
    if scheme in ("ipc", "inproc"):
        return True
    host = rest.rsplit(":", 1)[0].strip("[]") if ":" in rest else rest
    if scheme != "tcp" or not host:
        return False
    if is_loopback(host) or host in ("*", "0.0.0.0", "::"):
        return True
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_DGRAM) as s:
            s.bind((host, 0))  # only a local address binds; nothing is sent
        return True
    except OSError:
        return False


class BlackBoxView:
    """The black-box directory as the page sees it; `why` says why it is not served."""

    def __init__(self, directory: str | Path | None, why: str = "") -> None:
        self.dir = Path(directory) if directory else None
        self.why = why
        self._cache: dict[tuple[str, float, int], dict[str, Any]] = {}  # files are written once

    @classmethod
    def from_config(cls, config_path: str | None) -> BlackBoxView:
        if not config_path:
            return cls(None, "start the console with --config SERVICE.toml to list them")
        from ehss_rt.config import load_config

        cfg = load_config(config_path)
        if not cfg.blackbox.dir:
            return cls(None, f"the service's [blackbox] dir is not set in {config_path}")
        if not local_endpoint(cfg.channel.command_endpoint):
            return cls(None, "the service is not on this machine "
                       f"({cfg.channel.command_endpoint}): use ehss-host blackbox list there")
        return cls(cfg.blackbox.dir)

    @property
    def available(self) -> bool:
        return self.dir is not None

    def rows(self) -> list[dict[str, Any]]:
        """Newest first: name, fault code, period, message, wall time (UTC ISO), bytes."""
        if self.dir is None or not self.dir.is_dir():
            return []
        cache: dict[tuple[str, float, int], dict[str, Any]] = {}
        for p in self.dir.glob(f"{PREFIX}*.mcap"):
            st = p.stat()
            key = (p.name, st.st_mtime, st.st_size)
            row = self._cache.get(key)
            if row is None:  # a new file: read its fault record once (a whole MCAP read)
                r = list_file(p)
                t = datetime.datetime.fromtimestamp(st.st_mtime, datetime.UTC)
                row = {"name": p.name, "code": r["code"], "period": r["period"],
                       "message": r["message"], "bytes": st.st_size, "mtime": st.st_mtime,
                       "time": t.isoformat(timespec="seconds").replace("+00:00", "Z")}
            cache[key] = row
        self._cache = cache  # removed files (the writer's max_files/max_mb) drop out
        return sorted(cache.values(), key=lambda r: -r["mtime"])

    def path(self, name: str) -> Path | None:
        """The file `name` in the directory, or None (no paths from outside it)."""
        if self.dir is None or "/" in name or "\\" in name or not name.startswith(PREFIX):
            return None
        p = self.dir / name
        return p if p.suffix == ".mcap" and p.is_file() else None
