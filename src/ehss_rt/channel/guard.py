"""No unauthenticated network exposure: checks made before the host link binds.

- A bind address that is not loopback without ``curve = true`` is refused, unless the
  config says ``allow_insecure_network = true`` (then the start banner, `hello` and
  health say so, every time).
- A secret key file that its group or others may read is refused, naming the file (as
  ssh refuses a private key with open permissions).
"""

from __future__ import annotations

import ipaddress
import stat
from pathlib import Path

from ehss_rt.channel.config import ChannelConfig

_LOOPBACK_NAMES = frozenset(("localhost", "ip6-localhost", "ip6-loopback"))


class ExposureError(ValueError):
    """The host link would be reachable from a network without authentication, or a
    secret key is readable by others."""


def bind_host(bind: str) -> str:
    """The host part of a ZeroMQ endpoint without its port (``tcp://HOST``)."""
    transport, sep, rest = bind.partition("://")
    if not sep:
        return bind
    if transport in ("ipc", "inproc"):
        return ""  # local by construction
    host = rest.rsplit(":", 1)[0] if rest.count(":") == 1 else rest
    host = host.strip("[]")
    return host.split(";")[-1]  # tcp://src;dst: the address bound is after ';'


def is_loopback(bind: str) -> bool:
    """True if `bind` can only be reached from this machine."""
    if bind.partition("://")[0] in ("ipc", "inproc"):
        return True
    host = bind_host(bind)
    if host in _LOOPBACK_NAMES or host == "lo":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # '*', an interface name or a host name: assume reachable


def check_secret_key(path: str | Path) -> None:
    """Refuse a secret key file readable by its group or others."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise ExposureError(f"{p}: no such key file") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ExposureError(
            f"{p}: secret key is accessible by others (mode {stat.S_IMODE(mode):04o}); "
            f"run: chmod 600 {p}"
        )


def check_exposure(cfg: ChannelConfig) -> str | None:
    """Raise ExposureError when the host link must not start; else return the warning to
    show in the banner and health (None when there is nothing to say)."""
    if cfg.curve:
        check_secret_key(cfg.curve_server_secret)
        return None
    if is_loopback(cfg.bind):
        return None
    if not cfg.allow_insecure_network:
        raise ExposureError(
            f"channel.bind: {cfg.bind!r} is not a loopback address and channel.curve is "
            "off: anyone on that network could command the axis. Set curve = true (keys: "
            "ehss-host keygen), or allow_insecure_network = true to accept the risk"
        )
    return (
        f"INSECURE: host link on {cfg.bind} without CURVE (allow_insecure_network = true): "
        "anyone on that network can command the axis"
    )

