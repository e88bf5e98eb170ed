"""Recordings that survive a crash: `ehss-host record` and `ehss-host run
--record x.mcap` as real processes against a real service and host link; `kill -9` of
the recorder leaves an MCAP file that holds every sample up to its last flush (no gap),
and the reader says it was cut short; rotation splits a recording without losing a
sample; a complete run's file carries its indices."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
from channel_harness import running_service

from ehss_rt.host.recorded_run import Recording
from ehss_rt.procs import EHSS_HOST as HOST
from ehss_rt.telemetry_mcap import read_mcap

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def service():
    # realistic timing is not under test: never latch overruns on a loaded machine
    with running_service(loop={"max_consecutive_overruns": 100000}) as (svc, srv):
        yield svc, ["--command", srv.command_endpoint, "--telemetry", srv.telemetry_endpoint]


def _contiguous(rec: Recording) -> bool:
    s = rec.cols["seq"]
    return bool(s) and s == list(range(s[0], s[0] + len(s)))


def test_kill_9_leaves_every_sample_up_to_the_last_flush(service, tmp_path: Path) -> None:
    svc, ep = service
    out = tmp_path / "crash.mcap"
    p = subprocess.Popen([*HOST, "record", str(out), *ep], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not out.exists():
            time.sleep(0.05)
        time.sleep(0.2)
        size = out.stat().st_size  # header, config and schema: flushed at open
        heads: list[int] = []
        t_flush = 0.0
        while time.monotonic() < deadline and len(heads) < 2:
            time.sleep(0.02)
            if out.stat().st_size > size:  # a chunk of samples reached the disk
                size = out.stat().st_size
                # one flush (every 1 s) can reach the disk in more than one write: a
                # growth within half a second of the last is the rest of that flush
                if time.monotonic() - t_flush > 0.5:
                    heads.append(svc.telemetry.head)
                    t_flush = time.monotonic()
        p.send_signal(signal.SIGKILL)  # right after the second chunk
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL
    rec = read_mcap(out)
    assert rec.meta["cut_short"] is True
    assert "no end record" in rec.meta["cut_reason"] or "EndOfFile" in rec.meta["cut_reason"]
    assert rec.meta["config"]["loop"]["rate_hz"] == 1000.0  # the header came through
    assert len(heads) == 2 and _contiguous(rec)  # no gap
    # every sample the service had made when the first chunk landed is in the file
    # (the second chunk was flushed after it): a crash costs at most one flush period
    assert rec.cols["seq"][-1] + 1 >= heads[0]


def test_record_rotates_by_time_without_losing_a_sample(service, tmp_path: Path) -> None:
    _, ep = service
    out = tmp_path / "rot.mcap"
    r = subprocess.run([*HOST, "record", str(out), "--seconds", "2.2", "--rotate-s", "0.7",
                        "--json", *ep], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert len(summary["files"]) >= 3 and summary["lost"] == 0
    seqs: list[int] = []
    for f in summary["files"]:
        part = read_mcap(f)
        assert part.meta["cut_short"] is False and part.lost == 0
        seqs += part.cols["seq"]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len(seqs) == summary["samples"]


def test_record_validates_its_arguments(service, tmp_path: Path) -> None:
    _, ep = service
    r = subprocess.run([*HOST, "record", str(tmp_path / "x.mcap"), "--rotate-mb", "0", *ep],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "--rotate-mb must be > 0, got 0.0" in r.stderr


def test_run_record_mcap_writes_as_it_records(service, tmp_path: Path) -> None:
    _, ep = service
    out = tmp_path / "run.mcap"
    r = subprocess.run([*HOST, "run", "--reference", "exp-sine", "--controller", "pid",
                        "--duration", "1.5", "--approach", "--record", str(out), "--json", *ep],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    rec = Recording.load(out)
    assert rec.meta["cut_short"] is False
    assert len(rec) == res["samples"] == 1500 and rec.lost == 0 and _contiguous(rec)
    assert rec.meta["indices"]["Me_mm"] == res["indices"]["Me_mm"] > 0.0
    # the indices accumulated while streaming are the array ones of the file's samples
    from ehss_rt.indices import tracking_indices

    t = rec.array("t") - (rec.array("t")[0] - 1e-3)
    ref = tracking_indices(t, rec.array("x"), rec.array("ref"), rec.array("u"))
    assert abs(ref.Me_mm - res["indices"]["Me_mm"]) < 1e-12
    assert abs(ref.sigma_mm - res["indices"]["sigma_mm"]) < 1e-9
