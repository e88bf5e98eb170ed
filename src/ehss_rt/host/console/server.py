"""Bind, decide about the token, print the URL, run uvicorn."""

from __future__ import annotations

import ipaddress
import secrets
import socket
import sys
import threading
import webbrowser
from pathlib import Path

from ehss_rt.host.connect import Endpoints


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def choose_token(host: str, token: str | None) -> str | None:
    """The token the console requires: the one given, else a fresh one for any bind that
    is not loopback, else none."""
    if token:
        return token
    return None if is_loopback(host) else secrets.token_urlsafe(24)


def serve_console(ep: Endpoints, host: str = "127.0.0.1", port: int = 8080,
                  token: str | None = None, open_browser: bool = False,
                  record_dir: str | Path = "console-recordings", window_s: float = 10.0,
                  service_config: str | None = None) -> int:
    try:
        import uvicorn

        from ehss_rt.host.console.app import make_app
        from ehss_rt.host.console.blackbox_view import BlackBoxView
        from ehss_rt.host.console.guard import Guard
        from ehss_rt.host.console.link import ServiceLink
    except ImportError as exc:
        print(f"ehss-host console needs the 'console' extra (pip install 'ehss-rt[console]'):"
              f" {exc}", file=sys.stderr)
        return 2
    loopback = is_loopback(host)
    token = choose_token(host, token)
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(64)
    port = sock.getsockname()[1]
    allowed = ({f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"}
               if loopback and not token else None)
    link = ServiceLink(ep, window_s=window_s, record_dir=record_dir)
    # the service's black-box files, when its TOML is given and it runs on this machine
    app = Guard(make_app(link, BlackBoxView.from_config(service_config)), token, allowed)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    url = f"http://{shown}:{port}/" + (f"?token={token}" if token else "")
    print(f"ehss-host console: {url}  (service {ep.command}, telemetry {ep.telemetry})",
          file=sys.stderr, flush=True)
    if token and not loopback:
        print(f"ehss-host console: token {token} (required on every request)",
              file=sys.stderr, flush=True)
    config = uvicorn.Config(app, log_level="warning", ws="websockets-sansio", lifespan="on",
                            ws_max_size=8 * 1024 * 1024)
    server = uvicorn.Server(config)
    if open_browser:
        threading.Timer(0.5, webbrowser.open, (url,)).start()
    server.run(sockets=[sock])
    return 0
