"""msgpack on the wire: one message = one msgpack object (a map) in one ZeroMQ frame.

Strings are UTF-8 ``str``, binary is ``bin``, floats are float64; no ext types,
no non-string map keys. Anything else is a CodecError (reply code ``bad_msgpack``).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack

# Structural limits of a request (measured with `ehss-rt bench fuzz`): no request
# has more than a few dozen keys in a map or nests deeper than a few levels, and beyond
# them validation runs in C for milliseconds (a 5000-key spec: 108 ms) while holding the
# GIL that the 1 kHz loop needs. Sequences (waypoints) are not limited here.
MAX_MAP_LEN = 64
MAX_DEPTH = 16


def _too_deep(obj: Any, limit: int) -> bool:
    """True if containers nest deeper than `limit` (pure Python: the loop can preempt it)."""
    stack = [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if d > limit:
            return True
        if isinstance(o, dict):
            stack.extend((v, d + 1) for v in o.values() if isinstance(v, dict | list))
        elif isinstance(o, list):
            stack.extend((v, d + 1) for v in o if isinstance(v, dict | list))
    return False


class CodecError(ValueError):
    """The bytes are not one acceptable msgpack object."""


def encode(obj: Any) -> bytes:
    """Pack a message. NaN/inf are allowed outbound (telemetry of a faulted sample)."""
    return msgpack.packb(obj, use_bin_type=True)


def _no_ext(code: int, data: bytes) -> Any:
    raise CodecError(f"msgpack ext type {code} not allowed")


def _why(exc: Exception, data: bytes) -> str:
    """The unpacker's words, or ours when it has none (FormatError: a reserved byte)."""
    return str(exc) or "a reserved byte (0xc1) or a type msgpack does not define, " \
        f"in the {len(data)} bytes starting 0x{data[:8].hex()}"


def decode(data: bytes, max_bytes: int | None = None) -> Any:
    """Unpack exactly one msgpack object or raise CodecError saying what is wrong."""
    if max_bytes is not None and len(data) > max_bytes:
        raise CodecError(f"message of {len(data)} bytes exceeds {max_bytes}")
    if not data:
        raise CodecError("empty message")
    try:
        # strict_map_key: keys must be str/bytes; raw=False: str must be valid UTF-8.
        obj = msgpack.unpackb(
            data, raw=False, strict_map_key=True, ext_hook=_no_ext, use_list=True,
            max_map_len=MAX_MAP_LEN,
        )
    except CodecError:
        raise
    except msgpack.ExtraData:
        raise CodecError("trailing bytes after the msgpack object") from None
    except UnicodeDecodeError:
        raise CodecError("a string is not valid UTF-8") from None
    except ValueError as exc:
        if "map_len" in str(exc) or "exceeds max_map_len" in str(exc):
            raise CodecError(f"a map has more than {MAX_MAP_LEN} keys") from None
        raise CodecError(f"not msgpack: {type(exc).__name__}: {_why(exc, data)}") from None
    except Exception as exc:  # msgpack raises several kinds (ValueError, StackError, ...)
        raise CodecError(f"not msgpack: {type(exc).__name__}: {_why(exc, data)}") from None
    if _too_deep(obj, MAX_DEPTH):
        raise CodecError(f"containers nested deeper than {MAX_DEPTH} levels")
    return obj


def has_nonfinite(obj: Any) -> bool:
    """True when any float inside obj is NaN or infinite (used in tests and tools)."""
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(has_nonfinite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return any(has_nonfinite(v) for v in obj)
    return False
