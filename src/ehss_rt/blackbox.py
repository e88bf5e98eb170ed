"""The fault black box: on every latched fault, the last `pre_s` (10 s) of telemetry and
the `post_s` (1 s) after it, with the fault record and the whole config, into one MCAP
file (ehss_rt.telemetry_mcap's layout; `ehss-host blackbox list|plot` reads them).

A thread of its own, never the loop's: it watches the supervisor's latched-fault counter
and its log of the last 64 fault records (set by the loop, kept past a reset; every fault
gets its file, however fast they came) and reads the telemetry ring as a second reader,
as the host link does (the ring holds 16.4 s, so a writer up to 5 s late still finds every
sample; samples it did not find are counted in the file as ``lost``). Disk use is bounded:
beyond `max_files` files or `max_mb` megabytes the oldest go first."""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from ehss_rt.telemetry import TelemetryRing

PREFIX = "fault-"


class BlackBoxConfig(BaseModel):
    """``[blackbox]``: where the fault records go ("" = off, the default)."""

    model_config = ConfigDict(extra="forbid")

    dir: str = Field("", description="directory of the fault files; empty = no black box")
    pre_s: float = Field(10.0, ge=0.0, le=15.0, description="telemetry kept before the fault")
    post_s: float = Field(1.0, ge=0.0, le=5.0, description="telemetry kept after the fault")
    max_files: int = Field(100, ge=1, le=100_000, description="oldest removed beyond this")
    max_mb: float = Field(500.0, gt=0.0, le=1e6, description="oldest removed beyond this")


class BlackBox:
    """Writer thread for one Service (``start()`` / ``stop()``)."""

    def __init__(self, service: Any, cfg: BlackBoxConfig, poll_s: float = 0.02) -> None:
        self.svc = service
        self.cfg = cfg
        self.dir = Path(cfg.dir)
        self.poll_s = poll_s
        self.period = float(service.period)
        self.written: list[Path] = []
        self.removed = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seen = service.sup.faults
        self._pending: list[dict[str, Any]] = []

    def start(self) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        self._thread = threading.Thread(target=self._main, name="ehss-rt-blackbox", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Write what is pending (with the post-fault samples there are), then stop."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    # ------------------------------------------------------------------ the thread
    def _main(self) -> None:
        while True:
            stopping = self._stop.is_set()
            try:
                self._watch()
                self._write_due(force=stopping)
            except Exception as exc:  # never take the service down; say it in health
                self.errors.append(f"{type(exc).__name__}: {exc}")
            if stopping:
                return
            self._stop.wait(self.poll_s)

    def _watch(self) -> None:
        sup = self.svc.sup
        if sup.faults == self._seen:
            return
        log = list(sup.fault_log)  # one C-level copy: the loop thread may append meanwhile
        new = [(n, rec) for n, rec in log if n > self._seen]
        if not new:
            return  # counted, not yet logged: the next look has it
        # older than the log holds (FAULT_LOG_LEN latched between two looks): said in the file
        missed = new[0][0] - self._seen - 1
        self._seen = new[-1][0]
        utc = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        for i, (n, rec) in enumerate(new):
            self._pending.append({"fault": rec, "period": rec["period"], "latched_count": n,
                                  "missed": missed if i == 0 else 0, "utc": utc})

    def _write_due(self, force: bool) -> None:
        ring: TelemetryRing = self.svc.telemetry
        post = round(self.cfg.post_s / self.period)
        while self._pending:
            ev = self._pending[0]
            if ring.head <= ev["period"] + post and not force:
                return  # the post-fault second is not complete yet
            self._pending.pop(0)
            self._write(ev, ring)

    def _write(self, ev: dict[str, Any], ring: TelemetryRing) -> None:
        from ehss_rt.telemetry_mcap import McapWriter

        k = ev["period"]
        lo = max(0, k - round(self.cfg.pre_s / self.period))
        hi = k + round(self.cfg.post_s / self.period) + 1
        cols, _ = ring.read(lo, hi - lo)
        got = len(cols["seq"])
        code = ev["fault"]["code"]
        path = self.dir / f"{PREFIX}{ev['utc']}-{code}-{k}.mcap"
        meta = {"blackbox": {"fault": ev["fault"], "code": code, "period": k,
                             "latched_count": ev["latched_count"], "missed_before": ev["missed"],
                             "from_seq": lo,
                             "to_seq": hi, "pre_s": self.cfg.pre_s, "post_s": self.cfg.post_s},
                "config": self.svc.config.model_dump(mode="json")}
        w = McapWriter(path, TelemetryRing.FIELDS, meta, flush_s=3600.0)
        for i in range(0, got, 1000):
            w.write({f: v[i:i + 1000] for f, v in cols.items()})
        w.close({"lost": (hi - lo) - got})
        self.written.append(path)
        self._prune()

    def _prune(self) -> None:
        files = sorted(self.dir.glob(f"{PREFIX}*.mcap"), key=lambda p: p.stat().st_mtime)
        total = sum(p.stat().st_size for p in files)
        limit = self.cfg.max_mb * 1e6
        while files and (len(files) > self.cfg.max_files or total > limit):
            old = files.pop(0)
            total -= old.stat().st_size
            with contextlib.suppress(FileNotFoundError):
                old.unlink()
            self.removed += 1

    def health(self) -> dict[str, Any]:
        return {"dir": str(self.dir), "written": len(self.written), "removed": self.removed,
                "pending": len(self._pending), "errors": self.errors[-3:]}


def list_files(directory: str | Path) -> list[dict[str, Any]]:
    """The black-box files in `directory`, oldest first, with their fault records."""
    files = sorted(Path(directory).glob(f"{PREFIX}*.mcap"), key=lambda p: p.stat().st_mtime)
    return [list_file(p) for p in files]


def list_file(p: Path) -> dict[str, Any]:
    """One black-box file's row of `list_files` (also the console's list)."""
    from ehss_rt.telemetry_mcap import read_mcap

    rec = read_mcap(p)
    bb = rec.meta.get("blackbox", {})
    return {"file": str(p), "code": bb.get("code"), "period": bb.get("period"),
            "message": (bb.get("fault") or {}).get("message"), "samples": len(rec),
            "lost": rec.lost, "cut_short": rec.meta.get("cut_short"),
            "bytes": p.stat().st_size}
