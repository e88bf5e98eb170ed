"""The telemetry ring: reads in order, gives the next seq, skips what was overwritten
(a gap in seq), and two readers read independently."""

from __future__ import annotations

import pytest

from ehss_rt.telemetry import TelemetryRing


def _fill(ring: TelemetryRing, n: int) -> None:
    for k in range(n):
        ring.write(k * 1e-3, 2, 0.0, k * 1e-6, 1.0, 2.0, 0.5, 0.0, 0, 1.0, 2.0, 0)


def test_ring_read_in_order_and_next_seq() -> None:
    ring = TelemetryRing(capacity=16)
    _fill(ring, 10)
    cols, nxt = ring.read(3, 4)
    assert cols["seq"] == [3, 4, 5, 6] and nxt == 7
    assert set(cols) == set(TelemetryRing.FIELDS)
    cols, nxt = ring.read(nxt, 100)
    assert cols["seq"] == [7, 8, 9] and nxt == 10
    cols, nxt = ring.read(10, 5)
    assert cols["seq"] == [] and nxt == 10


def test_ring_overwritten_samples_are_skipped_and_seen_as_gap() -> None:
    ring = TelemetryRing(capacity=16)
    _fill(ring, 40)  # wrapped twice
    cols, nxt = ring.read(0, 100)
    assert cols["seq"][0] == 40 - 16 + 1  # the oldest safe sample
    assert cols["seq"] == list(range(25, 40)) and nxt == 40
    assert ring.last()["seq"] == 39
    with pytest.raises(ValueError):
        TelemetryRing(capacity=1000)  # not a power of two


def test_two_readers_each_keep_their_own_place() -> None:
    """A second reader (a recorder, a fault black box) beside the host link's."""
    ring = TelemetryRing(capacity=16)
    _fill(ring, 6)
    a, na = ring.read(0, 4)
    b, nb = ring.read(2, 100)
    assert a["seq"] == [0, 1, 2, 3] and b["seq"] == [2, 3, 4, 5]
    _fill(ring, 3)  # the writer goes on: seq 6, 7, 8
    a2, _ = ring.read(na, 100)
    b2, _ = ring.read(nb, 100)
    assert a2["seq"] == [4, 5, 6, 7, 8] and b2["seq"] == [6, 7, 8]
