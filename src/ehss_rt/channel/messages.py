"""Every message of the host link as a pydantic v2 model (see docs/protocol.md).

One envelope for all: ``{"v": PROTOCOL_VERSION, "id": <request id>, "type": <name>, ...}``
with the message's own fields beside the envelope's (a flat map, easy from any language).
Models are strict (no "1.5" -> 1.5 coercion), forbid unknown fields and reject NaN/inf,
so a value that reaches the service is exactly what the host meant.
"""

from __future__ import annotations

from typing import Annotated, Any, Final, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationError,
    field_validator,
)

from ehss_rt.errors import CodedError

PROTOCOL_VERSION: Final = 1

# Limits a client can rely on (also in docs/protocol.md).
MAX_ID_LEN = 64
MAX_NAME_LEN = 32
MAX_PARAMS = 32
MAX_PARAM_LIST = 64
MAX_GAINS = 64
MAX_WAYPOINTS = 100_000
MAX_STREAM_POINTS = 1_000
MAX_RATE_HZ = 10_000.0

Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME_LEN, pattern=r"^[A-Za-z0-9_.\-]+$")]
RequestId = int | Annotated[str, Field(max_length=MAX_ID_LEN)]
Finite = float  # with allow_inf_nan=False below every float is finite


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True)


class Envelope(_Strict):
    """The part every message has; checked before the body so errors are specific."""

    model_config = ConfigDict(strict=True, extra="allow", allow_inf_nan=False, frozen=True)

    v: int
    id: RequestId
    type: Annotated[str, Field(max_length=MAX_NAME_LEN)]


class _Request(_Strict):
    v: Literal[1] = PROTOCOL_VERSION
    id: RequestId = 0
    type: str  # each request narrows it to its own Literal name


# --- read-only requests (any client) -------------------------------------------------


class Hello(_Request):
    """Server name, version, protocol, limits and the decoding tables."""

    type: Literal["hello"] = "hello"
    client: Annotated[str, Field(max_length=MAX_ID_LEN)] = ""  # a name for logs/health


class Status(_Request):
    type: Literal["status"] = "status"


class Health(_Request):
    type: Literal["health"] = "health"


class GetConfig(_Request):
    """The service's whole validated configuration (for recordings and audits)."""

    type: Literal["config"] = "config"


# --- the claim ------------------------------------------------------------------------


class Claim(_Request):
    """Become the commander (one client at a time)."""

    type: Literal["claim"] = "claim"


class Release(_Request):
    """Give the claim up."""

    type: Literal["release"] = "release"


class Heartbeat(_Request):
    type: Literal["heartbeat"] = "heartbeat"


# --- commands (only the client holding the claim) -----------------------------------


class Activate(_Request):
    type: Literal["activate"] = "activate"


class Deactivate(_Request):
    type: Literal["deactivate"] = "deactivate"


class SelectController(_Request):
    type: Literal["select_controller"] = "select_controller"
    name: Name


class SetGains(_Request):
    type: Literal["set_gains"] = "set_gains"
    controller: Name
    gains: Annotated[dict[Name, Finite], Field(min_length=1, max_length=MAX_GAINS)]


ParamValue = Finite | Annotated[list[Finite], Field(max_length=MAX_PARAM_LIST)]


class NamedSpec(_Strict):
    """A parametric reference from the registry (units are the reference's: see docs)."""

    name: Name
    params: Annotated[dict[Name, ParamValue], Field(max_length=MAX_PARAMS)] = {}

    @field_validator("name")
    @classmethod
    def _not_waypoints(cls, v: str) -> str:
        if v == "waypoints":
            raise ValueError("waypoints take rate_hz and points, not params")
        return v


class WaypointsSpec(_Strict):
    """Positions [m] sampled at rate_hz, interpolated smoothly by the service."""

    name: Literal["waypoints"] = "waypoints"
    rate_hz: Annotated[float, Field(gt=0.0, le=MAX_RATE_HZ)]
    points: Annotated[list[Finite], Field(min_length=2, max_length=MAX_WAYPOINTS)]
    t0: Annotated[float, Field(ge=0.0, le=1e6)] = 0.0  # time of the first knot [s]


def _spec_tag(v: Any) -> str:
    name = v.get("name") if isinstance(v, dict) else getattr(v, "name", None)
    return "waypoints" if name == "waypoints" else "named"


TrajectorySpec = Annotated[
    Annotated[WaypointsSpec, Tag("waypoints")] | Annotated[NamedSpec, Tag("named")],
    Discriminator(_spec_tag),
]


class LoadTrajectory(_Request):
    type: Literal["load_trajectory"] = "load_trajectory"
    spec: TrajectorySpec
    # run time [s]; the axis then holds the end point. None: runs until stop (a waypoint
    # trajectory ends with its last knot by itself).
    duration: Annotated[float, Field(gt=0.0, le=1e6)] | None = None
    # while active, a trajectory starting farther than supervisor.start_tolerance_m from
    # the axis is refused (trajectory_start) unless true: `start` then prepends an approach
    approach: bool = False


class Start(_Request):
    type: Literal["start"] = "start"
    approach: bool = False  # prepend a smooth approach move to the trajectory's start


class Stop(_Request):
    type: Literal["stop"] = "stop"


class Hold(_Request):
    type: Literal["hold"] = "hold"


class Reset(_Request):
    type: Literal["reset"] = "reset"


# [t [s] on the service clock, x [m]]; a list, since msgpack has no tuples
Setpoint = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class StreamSetpoints(_Request):
    type: Literal["stream_setpoints"] = "stream_setpoints"
    points: Annotated[list[Setpoint], Field(min_length=1, max_length=MAX_STREAM_POINTS)]

    @field_validator("points")
    @classmethod
    def _ascending(cls, v: list[list[float]]) -> list[list[float]]:
        for i in range(1, len(v)):
            if v[i][0] <= v[i - 1][0]:
                raise ValueError(f"setpoint times must increase (index {i})")
        return v


REQUEST_MODELS: dict[str, type[_Request]] = {
    m.model_fields["type"].default: m
    for m in (
        Hello, Status, Health, GetConfig, Claim, Release, Heartbeat, Activate, Deactivate,
        SelectController, SetGains, LoadTrajectory, Start, Stop, Hold, Reset, StreamSetpoints,
    )
}
READ_ONLY = frozenset({"hello", "status", "health", "config", "claim", "release", "heartbeat"})
Request = Annotated[
    Hello | Status | Health | GetConfig | Claim | Release | Heartbeat | Activate | Deactivate
    | SelectController | SetGains | LoadTrajectory | Start | Stop | Hold | Reset
    | StreamSetpoints,
    Field(discriminator="type"),
]
REQUEST_ADAPTER: TypeAdapter[Any] = TypeAdapter(Request)


# --- replies and publications ---------------------------------------------------------


# The server builds every reply and publication with these (one place for their keys;
# docs/protocol.md describes them). Plain dicts: they go straight to msgpack.


def ok_reply(req_id: Any, re: str, data: dict[str, Any]) -> dict[str, Any]:
    """The answer to an accepted request: `re` is the request's type."""
    return {"v": PROTOCOL_VERSION, "id": req_id, "type": "ok", "re": re, "data": data}


def error_reply(req_id: Any, re: str | None, code: str, message: str) -> dict[str, Any]:
    """The answer to a refused request; id/re None when the request could not be read."""
    return {"v": PROTOCOL_VERSION, "id": req_id, "type": "error", "re": re, "code": code,
            "message": message}


def telemetry_batch(cols: dict[str, list[Any]]) -> dict[str, Any]:
    """Consecutive samples (one per loop period) as columns; seq0: the first one's seq."""
    seqs = cols["seq"]
    return {"v": PROTOCOL_VERSION, "type": "telemetry", "seq0": seqs[0], "n": len(seqs),
            "cols": cols}


def health_message(t: float, health: dict[str, Any]) -> dict[str, Any]:
    return {"v": PROTOCOL_VERSION, "type": "health", "t": t, **health}


# --- error codes (docs/protocol.md lists each with its meaning) ---------------------

ERROR_CODES: dict[str, str] = {
    "bad_msgpack": "the bytes are not one msgpack object",
    "bad_envelope": "not a map, or v/id/type missing or of the wrong type",
    "unsupported_version": "v is not the protocol version this server speaks",
    "unknown_type": "type names no request",
    "invalid_field": "a field is missing, unknown, of the wrong type or out of its limits",
    "nonfinite": "a number is NaN or infinite",
    "not_claimed": "a command from a client that does not hold the claim",
    "claimed_by_other": "claim refused: another client holds it",
    "unknown_controller": "no controller of that name",
    "gains_out_of_bounds": "gains rejected by the controller's bounds",
    "trajectory_limits": "the trajectory leaves the stroke/velocity/acceleration limits",
    "trajectory_start": "the trajectory starts too far from the axis (start_tolerance_m)",
    # from the service (ehss_rt.commands), passed through unchanged
    "bad_gains": "the merged gains fail the controller's own check",
    "bad_trajectory": "the trajectory spec cannot be built",
    "stream_full": "more setpoints than the stream buffer has room for",
    "bad_args": "arguments the service cannot use",
    "not_active": "start/hold/stream_setpoints while the axis is not active",
    "no_trajectory": "start with nothing loaded",
    "faulted": "activate while a fault is latched: reset first",
    "no_measurement": "activate without a good measurement to start from",
    "not_keeping_time": "activate while the loop is not keeping time (health: timing)",
    "not_running": "the service's loop is not running",
    "unknown_op": "an operation the service does not know",
    "bad_transition": "a lifecycle event the supervisor's transition table refuses",
    "timeout": "the control loop did not take the request in time",
    "busy": "the server is shutting down",
    "internal": "an unexpected server error (reported, never raised into the loop)",
}


class MessageError(CodedError):
    """A request that cannot be accepted; becomes one error reply."""

    def __init__(self, code: str, message: str, req_id: Any = None, re: str | None = None):
        super().__init__(code, message)
        self.req_id, self.re = req_id, re


_TYPE_TAGS = frozenset({"int", "str", "float", "bool", "constrained-str", "named", "waypoints"})


def _is_type_tag(part: Any) -> bool:
    """pydantic puts union members and validators into error locations; hide them."""
    p = str(part)
    return isinstance(part, str) and (p in _TYPE_TAGS or "[" in p or p.startswith("function-"))


def _describe(exc: ValidationError) -> tuple[str, str]:
    errs = exc.errors(include_url=False)
    err = errs[0]
    loc = ".".join(str(p) for p in err["loc"] if not _is_type_tag(p)) or "<msg>"
    code = "nonfinite" if err["type"] == "finite_number" else "invalid_field"
    if err["type"] == "missing":
        msg = f"missing field {loc!r}"
    elif err["type"] == "extra_forbidden":
        msg = f"unknown field {loc!r}"
    else:
        msg = f"field {loc!r}: {err['msg']}"
    if len(errs) > 1:
        msg += f" (and {len(errs) - 1} more)"
    return code, msg


def parse_request(obj: Any) -> _Request:
    """A decoded msgpack object -> a request model, or MessageError naming the problem."""
    if not isinstance(obj, dict):
        raise MessageError("bad_envelope", f"message must be a map, got {type(obj).__name__}")
    req_id = obj.get("id")
    if not (isinstance(req_id, str | int) and not isinstance(req_id, bool)):
        req_id = None
    rtype = obj.get("type")
    re = rtype if isinstance(rtype, str) and len(rtype) <= MAX_NAME_LEN else None
    try:
        env = Envelope.model_validate(obj)
    except ValidationError as exc:
        _, msg = _describe(exc)
        raise MessageError("bad_envelope", msg, req_id, re) from None
    if env.v != PROTOCOL_VERSION:
        raise MessageError(
            "unsupported_version",
            f"protocol version {env.v} not supported; this server speaks {PROTOCOL_VERSION}",
            req_id, re,
        )
    model = REQUEST_MODELS.get(env.type)
    if model is None:
        raise MessageError(
            "unknown_type", f"unknown request type {env.type!r}; known: {sorted(REQUEST_MODELS)}",
            req_id, None,
        )
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        code, msg = _describe(exc)
        raise MessageError(code, msg, req_id, re) from None


def request_args(req: _Request) -> dict[str, Any]:
    """The body of a request (everything but the envelope), as plain Python values."""
    return req.model_dump(exclude={"v", "id", "type"})
