"""msgpack on the wire: one message = one msgpack object (a map) in one ZeroMQ frame.

Strings are UTF-8 ``str``, binary is ``bin``, floats are float64; no ext types,
no non-string map keys. Anything else is a CodecError (reply code ``bad_msgpack``).
"""

from __future__ import annotations

import math
from typing import Any

import msgpack


class CodecError(ValueError):
    """The bytes are not one acceptable msgpack object."""


def encode(obj: Any) -> bytes:
    """Pack a message. NaN/inf are allowed outbound (telemetry of a faulted sample)."""
    return msgpack.packb(obj, use_bin_type=True)


def _no_ext(code: int, data: bytes) -> Any:
    raise CodecError(f"msgpack ext type {code} not allowed")


def decode(data: bytes, max_bytes: int | None = None) -> Any:
    """Unpack exactly one msgpack object or raise CodecError saying what is wrong."""
    if max_bytes is not None and len(data) > max_bytes:
        raise CodecError(f"message of {len(data)} bytes exceeds {max_bytes}")
    if not data:
        raise CodecError("empty message")
    try:
        # strict_map_key: keys must be str/bytes; raw=False: str must be valid UTF-8.
        return msgpack.unpackb(
            data, raw=False, strict_map_key=True, ext_hook=_no_ext, use_list=True
        )
    except CodecError:
        raise
    except msgpack.ExtraData:
        raise CodecError("trailing bytes after the msgpack object") from None
    except UnicodeDecodeError:
        raise CodecError("a string is not valid UTF-8") from None
    except Exception as exc:  # msgpack raises several kinds (ValueError, StackError, ...)
        raise CodecError(f"not msgpack: {type(exc).__name__}: {exc}") from None


def has_nonfinite(obj: Any) -> bool:
    """True when any float inside obj is NaN or infinite (used in tests and tools)."""
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(has_nonfinite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return any(has_nonfinite(v) for v in obj)
    return False
