"""msgpack codec: round trips, and every kind of bad bytes is one CodecError."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ehss_rt.channel.codec import CodecError, decode, encode, has_nonfinite


def test_round_trip_of_a_request_map() -> None:
    msg = {"v": 1, "id": 7, "type": "stream_setpoints", "points": [[0.0, 0.001], [0.01, 2e-3]]}
    assert decode(encode(msg)) == msg


def test_bytes_stay_bytes_and_strings_stay_str() -> None:
    out = decode(encode({"b": b"\x00\xff", "s": "é"}))
    assert out == {"b": b"\x00\xff", "s": "é"}


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"", "empty"),
        (b"\xc1", "not msgpack"),  # 0xc1 is never used in msgpack
        (encode({"a": 1}) + b"\x01", "trailing"),
        (b"\x92\x01", "not msgpack"),  # array of 2 with one element: truncated
        (b"\xa2\xff\xfe", "UTF-8"),  # str of invalid UTF-8
        (msgpack.packb({1: 2}), "not msgpack"),  # int map key
        (msgpack.packb(msgpack.ExtType(5, b"xx")), "ext type 5"),
    ],
)
def test_bad_bytes_raise_codec_error_naming_the_problem(data: bytes, needle: str) -> None:
    with pytest.raises(CodecError, match=needle):
        decode(data)


def test_size_limit_is_checked_before_unpacking() -> None:
    with pytest.raises(CodecError, match="exceeds 10"):
        decode(encode("x" * 20), max_bytes=10)


def test_deep_nesting_is_refused_not_a_crash() -> None:
    with pytest.raises(CodecError):
        decode(b"\x91" * 100_000 + b"\x00")


def test_has_nonfinite_finds_nan_anywhere() -> None:
    assert has_nonfinite({"a": [1.0, {"b": math.inf}]})
    assert not has_nonfinite({"a": [1.0, {"b": 2}]})


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_either_decode_or_raise_codec_error(data: bytes) -> None:
    try:
        obj = decode(data)
    except CodecError:
        return
    assert decode(encode(obj)) == obj or has_nonfinite(obj)
