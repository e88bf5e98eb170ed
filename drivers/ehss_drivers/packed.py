"""A DBC message as one compiled `struct`: the per-period frames without cantools' dicts.

cantools encodes from and decodes to a dict of signal values: 4 / 2.3 us to encode /
decode one frame on a quiet machine here, 12 / 8 us on a loaded one, where the struct
does it in 3.5 / 5.6; the 1 kHz period sends two frames and reads two or three. For a
message whose signals are byte-aligned little-endian integers of 8, 16 or 32 bits (or a
flag alone in its byte), as every per-period frame of ``ehss.dbc`` is, the layout is a
struct format derived from the DBC itself (nothing hand-written): `pack_into` writes a
pre-built frame's data in place, `unpack` returns the physical values in signal order.
Scaling is cantools' own arithmetic (raw = round((value - offset) / scale), value =
raw * scale + offset), so the bytes and values are the same (tests/unit/test_packed.py).
"""

from __future__ import annotations

import struct
from typing import Any

from cantools.database.can import Message as DbcMessage

_FORMATS = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
            (32, False): "I", (32, True): "i"}


class PackedFrame:
    """`message`'s layout as a struct (ValueError if it is not byte-aligned)."""

    def __init__(self, message: DbcMessage) -> None:
        self.name = message.name
        self.length = message.length
        fmt = "<"
        pos = 0  # next byte
        names: list[str] = []
        scales: list[float] = []
        offsets: list[float] = []
        for s in sorted(message.signals, key=lambda s: s.start):
            if s.byte_order != "little_endian" or s.start % 8 or s.start // 8 < pos:
                raise ValueError(f"{message.name}.{s.name}: not a byte-aligned little-endian "
                                 "signal (pack it with cantools)")
            length = 8 if s.length == 1 and not s.is_signed else s.length  # a flag: its byte
            code = _FORMATS.get((length, bool(s.is_signed)))
            if code is None or s.conversion.is_float:
                raise ValueError(f"{message.name}.{s.name}: {s.length}-bit signal has no "
                                 "struct code (pack it with cantools)")
            fmt += "x" * (s.start // 8 - pos) + code
            pos = s.start // 8 + length // 8
            names.append(s.name)
            scales.append(s.scale)
            offsets.append(s.offset)
        if pos > self.length:
            raise ValueError(f"{message.name}: signals run past its {self.length} bytes")
        fmt += "x" * (self.length - pos)
        self.struct = struct.Struct(fmt)
        self.names = tuple(names)
        self.scales = tuple(scales)
        self.offsets = tuple(offsets)
        self._unscaled = all(sc == 1 and off == 0 for sc, off in zip(scales, offsets,
                                                                      strict=True))

    def raw(self, i: int, value: float) -> int:
        """Signal i's raw integer for a physical value, as cantools rounds it."""
        return round((value - self.offsets[i]) / self.scales[i])

    def pack_into(self, buf: Any, *raw: int) -> None:
        """Raw signal values (`raw`) into `buf` (a frame's bytearray), in signal order."""
        self.struct.pack_into(buf, 0, *raw)

    def unpack(self, data: Any) -> tuple[float, ...]:
        """The physical values of `data` (exactly `length` bytes), in signal order."""
        raw = self.struct.unpack_from(data)
        if self._unscaled:
            return raw
        return tuple(r * sc + off for r, sc, off in zip(raw, self.scales, self.offsets,
                                                         strict=True))
