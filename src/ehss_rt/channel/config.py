"""``[channel]``: the TCP host link (command ROUTER socket + telemetry PUB socket)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class ChannelConfig(BaseModel):
    """Where the host link listens, how it authenticates, and its limits.

    Defaults bind to loopback only: a rig is exposed to a network by an explicit
    ``bind`` plus ``curve = true``, never by accident.
    """

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="start the host link with the service")
    bind: str = Field("tcp://127.0.0.1", description="ZeroMQ address without the port")
    # 0 = any free port (the bound endpoints are logged and reported by the server)
    command_port: int = Field(7410, ge=0, le=65535, description="ROUTER socket (requests)")
    telemetry_port: int = Field(7411, ge=0, le=65535, description="PUB socket (telemetry)")

    # CURVE (zmq.auth): the server's secret key file and a directory of allowed client
    # public keys (as written by `ehss-host keygen`); a key not in the directory is refused.
    curve: bool = Field(False, description="encrypt and authenticate with CURVE")
    curve_server_secret: str = Field(
        "keys/server.key_secret", description="server secret key file (zmq.auth format)"
    )
    curve_allow_dir: str = Field(
        "keys/allowed", description="directory of allowed client *.key public key files"
    )
    # a non-loopback bind without CURVE is refused unless this says otherwise
    allow_insecure_network: bool = Field(
        False, description="allow a non-loopback bind without CURVE (banner and health warn)"
    )

    max_message_bytes: int = Field(
        1_048_576, ge=1024, le=64 * 1_048_576,
        description="ZMQ_MAXMSGSIZE: a larger inbound message is dropped by the socket",
    )
    heartbeat_timeout_s: float = Field(
        1.0, gt=0.05, le=60.0,
        description="commander silent this long loses the claim and the axis holds",
    )
    # what the service does with an active axis whose commander left: released the claim
    # while a trajectory or stream ran, closed its connection, or went silent
    on_commander_lost: Literal["hold", "deactivate"] = Field(
        "hold", description="a commander that leaves while the axis moves: hold the "
        "measured position (closed loop) or deactivate (valve null)"
    )
    telemetry_period_s: float = Field(0.01, gt=0.0009, le=1.0, description="batch period")
    telemetry_batch_max: int = Field(
        100, ge=1, le=10_000, description="samples per telemetry message at most"
    )
    max_requests_per_s: float = Field(
        2000.0, ge=10.0, le=1e6,
        description="request budget: beyond it requests wait in the socket (back-pressure "
        "on the sender, fair-queued per client) so a flood cannot starve the loop's process",
    )
    health_period_s: float = Field(1.0, gt=0.05, le=60.0, description="health message period")
    pub_hwm: int = Field(20_000, ge=100, description="PUB send high-water mark [messages]")
    request_timeout_s: float = Field(
        1.0, gt=0.0, le=30.0, description="how long a request may wait for the loop"
    )

    @model_validator(mode="after")
    def _distinct_ports(self) -> ChannelConfig:
        if self.command_port == self.telemetry_port != 0:
            raise ValueError("command_port and telemetry_port must differ")
        return self

    @property
    def command_endpoint(self) -> str:
        return f"{self.bind}:{self.command_port or '*'}"

    @property
    def telemetry_endpoint(self) -> str:
        return f"{self.bind}:{self.telemetry_port or '*'}"
