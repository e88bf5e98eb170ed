"""Where the service is and how to reach it: command-line flags shared by every
`ehss-host` subcommand, and a [channel] section of the service's own TOML as a shortcut."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

from ehss_rt.channel.client import DEFAULT_COMMAND, DEFAULT_TELEMETRY, Client, Telemetry


@dataclass
class Endpoints:
    command: str = DEFAULT_COMMAND
    telemetry: str = DEFAULT_TELEMETRY
    server_key: str | None = None  # server public key file (CURVE)
    client_secret: str | None = None  # this host's secret key file (CURVE)
    timeout: float = 2.0

    def client(self, name: str = "ehss-host") -> Client:
        return Client(self.command, timeout=self.timeout, name=name,
                      server_key=self.server_key, client_secret=self.client_secret)

    def telemetry_sub(self, health: bool = True) -> Telemetry:
        return Telemetry(self.telemetry, health=health, server_key=self.server_key,
                         client_secret=self.client_secret)


def add_connection_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("connection")
    g.add_argument("--config", default=None,
                   help="the service's TOML: take bind address, ports and CURVE from [channel]")
    g.add_argument("--command", default=None, help=f"command endpoint (default {DEFAULT_COMMAND})")
    g.add_argument("--telemetry", default=None,
                   help=f"telemetry endpoint (default {DEFAULT_TELEMETRY})")
    g.add_argument("--server-key", default=None, help="CURVE: server public key file")
    g.add_argument("--client-key", default=None, help="CURVE: this host's secret key file")
    g.add_argument("--timeout", type=float, default=2.0, help="reply timeout [s]")


def endpoints_from_args(args: argparse.Namespace) -> Endpoints:
    ep = Endpoints(timeout=args.timeout)
    if args.config:
        from ehss_rt.config import load_config

        ch = load_config(args.config).channel
        ep.command, ep.telemetry = ch.command_endpoint, ch.telemetry_endpoint
        if ch.curve and args.server_key is None:
            # by keygen's layout the public key sits beside the server's secret key
            ep.server_key = ch.curve_server_secret.removesuffix("_secret")
    ep.command = args.command or ep.command
    ep.telemetry = args.telemetry or ep.telemetry
    ep.server_key = args.server_key or ep.server_key
    ep.client_secret = args.client_key or ep.client_secret
    return ep
