"""A recorded run: every telemetry sample as columns, plus the metadata that says what was
run on what (config, versions, reference, controller).

CSV: ``# key: <json>`` header lines, then one header row of field names, then one row per
sample (``pandas.read_csv(path, comment="#")`` reads it). NPZ (``.npz``): the same columns
as float64/int64 arrays and the metadata as a JSON string in ``meta`` -- about 10x smaller
and exact. MCAP (``.mcap``): written while recording, crash-safe, for long runs
(ehss_rt.telemetry_mcap, the format the service's black box writes too).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehss_rt.telemetry_mcap import FORMAT, UNITS

INT_FIELDS = frozenset({"seq", "state", "controller", "fault"})


@dataclass
class Recording:
    fields: tuple[str, ...]
    meta: dict[str, Any] = field(default_factory=dict)
    cols: dict[str, list[Any]] = field(default_factory=dict)
    lost: int = 0  # samples missing inside the recorded range (sequence gaps)
    _next: int | None = None
    # a sink gets every kept slice as it arrives (a crash-safe file writer);
    # keep = False then holds nothing in memory (count says how many went through)
    sink: Any = None
    keep: bool = True
    count: int = 0

    def __post_init__(self) -> None:
        for f in self.fields:
            self.cols.setdefault(f, [])

    def __len__(self) -> int:
        return max(self.count, len(self.cols["seq"]) if "seq" in self.cols else 0)

    def add_batch(self, cols: dict[str, list[Any]], from_seq: int | None = None,
                  to_seq: int | None = None) -> int:
        """Append the samples of one telemetry batch with from_seq <= seq < to_seq;
        returns how many were kept. Gaps in seq are counted in `lost`."""
        seqs = cols["seq"]
        lo = 0
        hi = len(seqs)
        if from_seq is not None:
            while lo < hi and seqs[lo] < from_seq:
                lo += 1
        if to_seq is not None:
            while hi > lo and seqs[hi - 1] >= to_seq:
                hi -= 1
        if hi <= lo:
            return 0
        if self._next is None and from_seq is not None and seqs[lo] > from_seq:
            self.lost += seqs[lo] - from_seq  # the first samples never arrived
        if self._next is not None and seqs[lo] > self._next:
            self.lost += seqs[lo] - self._next
        if self.sink is not None:
            self.sink({f: cols[f][lo:hi] for f in self.fields})
        if self.keep:
            for f in self.fields:
                self.cols[f].extend(cols[f][lo:hi])
        self.count += hi - lo
        self._next = seqs[hi - 1] + 1
        return hi - lo

    def gaps(self) -> int:
        """Missing samples between the first and last recorded (recomputed from seq)."""
        s = self.cols.get("seq", [])
        return (s[-1] - s[0] + 1 - len(s)) if s else 0

    def array(self, name: str) -> np.ndarray:
        return np.asarray(self.cols[name], dtype=np.int64 if name in INT_FIELDS else float)

    # ------------------------------------------------------------------ files

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "units": UNITS, "samples": len(self), "lost": self.lost,
                **self.meta}
        if p.suffix == ".npz":
            arrays = {f: self.array(f) for f in self.fields}
            arrays["meta"] = np.array(json.dumps(meta, default=str))
            # numpy's stub types **kwds against its allow_pickle: bool keyword
            np.savez_compressed(p, **arrays)  # type: ignore[arg-type]
            return p
        with p.open("w", newline="") as fh:
            for k, v in meta.items():
                fh.write(f"# {k}: {json.dumps(v, default=str, sort_keys=True)}\n")
            w = csv.writer(fh)
            w.writerow(self.fields)
            cols = [self.cols[f] for f in self.fields]
            fmt = [(_int if f in INT_FIELDS else _float) for f in self.fields]
            for row in zip(*cols, strict=True):
                w.writerow([fn(v) for fn, v in zip(fmt, row, strict=True)])
        return p

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        p = Path(path)
        if p.suffix == ".mcap":  # written as recorded (ehss_rt.telemetry_mcap)
            from ehss_rt.telemetry_mcap import read_mcap

            got = read_mcap(p)
            return cls(got.fields, got.meta, got.cols, got.lost)
        if p.suffix == ".npz":
            with np.load(p) as z:
                meta_npz: dict[str, Any] = json.loads(str(z["meta"]))
                fields = tuple(k for k in z.files if k != "meta")
                rec = cls(fields, meta_npz)
                for f in fields:
                    rec.cols[f] = z[f].tolist()
            rec.lost = int(meta_npz.get("lost", 0))
            return rec
        meta: dict[str, Any] = {}
        with p.open(newline="") as fh:
            lines = fh.read().splitlines()
        i = 0
        while i < len(lines) and lines[i].startswith("# "):
            key, _, val = lines[i][2:].partition(": ")
            meta[key] = json.loads(val)
            i += 1
        reader = csv.reader(lines[i:])
        fields = tuple(next(reader))
        rec = cls(fields, meta)
        conv = [(int if f in INT_FIELDS else float) for f in fields]
        for row in reader:
            for f, fn, v in zip(fields, conv, row, strict=True):
                rec.cols[f].append(fn(v))
        rec.lost = int(meta.get("lost", 0))
        return rec


def _int(v: Any) -> str:
    return str(int(v))


def _float(v: Any) -> str:
    f = float(v)
    return repr(f) if math.isfinite(f) else str(f)  # repr: round-trips exactly
