"""The benches' own breakdowns: bench channel's round trip in stages (the commander's
send and reply times and the server's stage times, joined by request id), and bench
can's attribution of a `stale` fault to the end that was away."""

from __future__ import annotations

import pytest

from ehss_rt.bench.channel import PH_FLOOD, PH_TRAFFIC, _stage_breakdown

MS = 1e-3


def _server(rid: int, op: str, t0: float, loop: bool) -> dict[str, object]:
    st: dict[str, object] = {"id": rid, "type": op, "client": "bench-commander",
                             "deadline": t0 - 0.2 * MS, "quiet_wait": 0.0,
                             "recv": t0 + 0.3 * MS, "parsed": t0 + 0.35 * MS}
    t = t0 + 0.35 * MS
    if loop:
        st.update(queued=t + 0.05 * MS, applied=t + 0.65 * MS)
        t += 0.7 * MS
    else:
        t += 0.02 * MS
    st.update(answered=t, sent=t + 0.04 * MS)
    return st


def test_stages_join_by_id_and_add_up_to_the_round_trip() -> None:
    trips, stages = [], []
    for i in range(1, 201):
        op = "set_gains" if i % 2 else "status"
        t0 = i * 10 * MS
        st = _server(i, op, t0, op == "set_gains")
        stages.append(st)
        trips.append((PH_TRAFFIC, op, i, t0, float(st["sent"]) + 0.1 * MS))  # type: ignore[arg-type]
    # another client's request with a colliding id, and a flood-phase trip: both ignored
    stages.append({**_server(1, "status", 0.0, False), "client": "fuzzer"})
    trips.append((PH_FLOOD, "status", 999, 0.0, 1.0))
    by_op, st = _stage_breakdown(trips, stages, 1e-3)
    assert by_op["status"]["n"] == 100 and by_op["set_gains"]["n"] == 100
    assert by_op["status"]["p50"] == pytest.approx(0.3 + 0.05 + 0.02 + 0.04 + 0.1, abs=0.05)
    g = st["set_gains"]["all"]
    assert g["to_server"] == pytest.approx(0.3) and g["validate"] == pytest.approx(0.05)
    assert g["to_queue"] == pytest.approx(0.05) and g["wait_period"] == pytest.approx(0.6)
    assert g["back_from_loop"] == pytest.approx(0.05) and "handle" not in g
    s = st["status"]["all"]
    assert s["handle"] == pytest.approx(0.02) and "wait_period" not in s
    assert s["to_client"] == pytest.approx(0.1)
    assert s["send_phase_us_p50"] == pytest.approx(200.0)


def test_a_stale_fault_is_put_on_the_end_that_was_away() -> None:
    from ehss_rt.bench.can import _stale_cause

    stale = {"fault_counts": {"stale": 1}}
    quiet_loop = {"lateness_us": {"max": 300.0}}
    # the emulator read a SYNC 5 ms late: 4 stale periods at 1 kHz need 3 ms away
    why = _stale_cause(stale, {"late_read": 0}, {"sync_lag_max_ms": 5.0,
                                                 "syncs_lagged_a_period": 4},
                       quiet_loop, 1000.0, 3)
    assert why.startswith("the emulator process read a SYNC 5.0 ms") and "loop" not in why
    why = _stale_cause(stale, {"late_read": 2}, {"sync_lag_max_ms": 0.2},
                       {"lateness_us": {"max": 4000.0}}, 1000.0, 3)
    assert "service loop woke up to 4.0 ms late" in why and "2 sensor frames" in why
    assert "neither end" in _stale_cause(stale, {}, {"sync_lag_max_ms": 0.2}, quiet_loop,
                                         1000.0, 3)
    assert _stale_cause({"fault_counts": {}}, {}, {}, quiet_loop, 1000.0, 3) == ""
