"""The recording format: telemetry written as it arrives, in MCAP, crash-safe. The
service's black box writes it and the host app records and reads it, so it lives beside
the telemetry ring, not in either (host/recorded_run.py adds CSV and NPZ of the same
columns, `FORMAT` and `UNITS`).

Why MCAP (the `mcap` package, Foxglove's reference library, pure Python + zstd): it is
an append-only, chunked log made for robots that may die mid-recording. Every chunk is
self-contained and compressed, so a file cut by `kill -9` or a power loss is readable up
to its last complete chunk; the index and summary at the end are optional. Foxglove
Studio and the `mcap` CLI open it as they are. We close a chunk (and flush the file) at
least every `flush_s` (1 s), so a crash loses at most the last second, and nothing is
kept in memory beyond the open chunk: memory stays flat however long the recording.

Layout: metadata record ``ehss-rt recording`` (format, units, fields and the caller's
metadata: config, versions, trajectory; each value JSON) first; channel
``/ehss/telemetry`` (JSON-encoded column batches ``{"seq0", "n", "cols": {field: [..]}}``,
one message per telemetry batch, log time = the batch's first sample's loop time);
metadata ``ehss-rt end`` (samples, lost, indices) last, written by `close`. A file
without ``ehss-rt end`` was cut short: `read_mcap` says so (``meta["cut_short"]``).

pandas: ``pandas.DataFrame(read_mcap(p).cols)``; ``Recording.load(p)`` (host app) reads
the same file into a Recording.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

FORMAT = "ehss-rt recording 1"
UNITS = {
    "t": "s", "seq": "-", "state": "index", "ref": "m", "x": "m", "p1": "Pa", "p2": "Pa",
    "u": "V", "e": "m", "controller": "index", "lateness_us": "us", "compute_us": "us",
    "fault": "index",
}
TOPIC = "/ehss/telemetry"
META_START = "ehss-rt recording"
META_END = "ehss-rt end"


def _schema(fields: tuple[str, ...]) -> bytes:
    cols = {f: {"type": "array", "items": {"type": "number"}} for f in fields}
    return json.dumps({
        "title": "ehss-rt telemetry batch", "type": "object",
        "properties": {"seq0": {"type": "integer"}, "n": {"type": "integer"},
                       "cols": {"type": "object", "properties": cols}},
    }).encode()


class McapWriter:
    """Append telemetry batches to an MCAP file, a chunk closed every `flush_s`."""

    def __init__(self, path: str | Path, fields: tuple[str, ...],
                 meta: dict[str, Any] | None = None, flush_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fields = tuple(fields)
        self._fh = self.path.open("wb")
        # chunk_size large: chunks are closed by time (flush), not by size
        self._w = Writer(self._fh, chunk_size=64 << 20, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="ehss-rt")
        head = {"format": FORMAT, "units": UNITS, "fields": list(self.fields), **(meta or {})}
        self._w.add_metadata(META_START, {k: json.dumps(v, default=str) for k, v in head.items()})
        sid = self._w.register_schema("ehss_rt.TelemetryBatch", "jsonschema",
                                      _schema(self.fields))
        self._ch = self._w.register_channel(TOPIC, "json", sid)
        self.flush_s = flush_s
        self._next_flush = time.monotonic() + flush_s
        self.samples = 0
        self.bytes_flushed = 0
        self.flushes = 0
        self._closed = False
        self._w.flush()  # the header and metadata are on disk before the first sample

    def write(self, cols: dict[str, list[Any]], t_ns: int | None = None) -> None:
        """One telemetry batch (columns of equal length)."""
        seqs = cols["seq"]
        if not seqs:
            return
        body = {"seq0": seqs[0], "n": len(seqs), "cols": {f: cols[f] for f in self.fields}}
        if t_ns is None:
            t_ns = max(0, int(cols["t"][0] * 1e9)) if "t" in cols else time.time_ns()
        self._w.add_message(self._ch, log_time=t_ns, publish_time=t_ns,
                            data=json.dumps(body).encode(), sequence=seqs[0] & 0xFFFFFFFF)
        self.samples += len(seqs)
        if time.monotonic() >= self._next_flush:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and push it to the file (the crash-safe point)."""
        self._w.flush()
        self._next_flush = time.monotonic() + self.flush_s
        self.flushes += 1
        self.bytes_flushed = self._fh.tell()

    def close(self, end: dict[str, Any] | None = None) -> Path:
        """Write the end record, index and footer. Idempotent."""
        if not self._closed:
            self._closed = True
            info = {"samples": self.samples, **(end or {})}
            self._w.add_metadata(META_END, {k: json.dumps(v, default=str) for k, v in info.items()})
            self._w.finish()
            self._fh.close()
        return self.path


@dataclass
class McapTelemetry:
    """What `read_mcap` read: the columns, the metadata (start and end records merged,
    plus ``cut_short``, ``cut_reason``, ``samples``) and the samples missing in between."""

    fields: tuple[str, ...]
    meta: dict[str, Any] = field(default_factory=dict)
    cols: dict[str, list[Any]] = field(default_factory=dict)
    lost: int = 0

    def __len__(self) -> int:
        return len(self.cols.get("seq", ()))

    def gaps(self) -> int:
        """Missing samples between the first and last read (from seq)."""
        s = self.cols.get("seq", [])
        return (s[-1] - s[0] + 1 - len(s)) if s else 0


def read_mcap(path: str | Path) -> McapTelemetry:
    """Every sample up to the last complete chunk; ``meta["cut_short"]`` is True (and
    ``meta["cut_reason"]`` says why) when the writer never closed the file."""
    meta: dict[str, Any] = {}
    end: dict[str, Any] | None = None
    cols: dict[str, list[Any]] = {}
    fields: tuple[str, ...] = ()
    reason = ""
    with Path(path).open("rb") as fh:
        try:
            for rec in StreamReader(fh, record_size_limit=1 << 30).records:
                if isinstance(rec, Metadata):
                    vals = {k: json.loads(v) for k, v in rec.metadata.items()}
                    if rec.name == META_START:
                        meta.update(vals)
                        fields = tuple(vals.get("fields") or ())
                        cols = {f: [] for f in fields}
                    elif rec.name == META_END:
                        end = vals
                elif isinstance(rec, Message):
                    body = json.loads(rec.data)
                    for f in fields:
                        cols[f].extend(body["cols"][f])
        except (McapError, EOFError, ValueError, OSError) as exc:
            reason = f"{type(exc).__name__}: {exc}"  # a truncated tail: keep what came before
    out = McapTelemetry(fields, meta, cols)
    seqs = cols.get("seq", [])
    out.meta["cut_short"] = end is None
    if end is None:
        out.meta["cut_reason"] = reason or "no end record (the writer never closed the file)"
        out.lost = out.gaps()
    else:
        out.meta.update(end)
        out.lost = int(end.get("lost", out.gaps()))
    out.meta["samples"] = len(seqs)
    return out
