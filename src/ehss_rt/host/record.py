"""`ehss-host record OUT.mcap [--rotate-mb M] [--rotate-s S] [--seconds S]`: record the
telemetry stream continuously until stopped (SIGINT/SIGTERM, or after S seconds), as
`candump -l` or `rosbag record` do, written as it arrives (ehss_rt.telemetry_mcap:
chunks flushed every second, memory flat). With rotation the files are
OUT-0000.mcap, OUT-0001.mcap, ...: a new one when the current reaches M megabytes or
S seconds; each is complete on its own (own header and config).
"""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path
from typing import Any

from ehss_rt.channel.client import Client, Telemetry
from ehss_rt.telemetry_mcap import McapWriter


class Rotation:
    """The file name sequence and when to move to the next file."""

    def __init__(self, out: str | Path, max_bytes: float | None, max_s: float | None) -> None:
        self.out = Path(out)
        self.max_bytes, self.max_s = max_bytes, max_s
        self.index = 0

    @property
    def rotating(self) -> bool:
        return bool(self.max_bytes or self.max_s)

    def next_path(self) -> Path:
        if not self.rotating:
            return self.out
        p = self.out.with_name(f"{self.out.stem}-{self.index:04d}{self.out.suffix or '.mcap'}")
        self.index += 1
        return p

    def due(self, w: McapWriter, opened: float) -> bool:
        if self.max_bytes and w.bytes_flushed >= self.max_bytes:
            return True
        return bool(self.max_s and time.monotonic() - opened >= self.max_s)


def record(client: Client, tlm: Telemetry, out: str | Path, *, seconds: float | None = None,
           rotate_mb: float | None = None, rotate_s: float | None = None,
           stop: threading.Event | None = None, flush_s: float = 1.0) -> dict[str, Any]:
    """Record until `stop` is set or `seconds` passed; returns a summary."""
    if seconds is not None and not seconds > 0:
        raise ValueError(f"--seconds must be > 0, got {seconds}")
    for name, v in (("--rotate-mb", rotate_mb), ("--rotate-s", rotate_s)):
        if v is not None and not v > 0:
            raise ValueError(f"{name} must be > 0, got {v}")
    stop = stop or threading.Event()
    hello = client.hello()
    fields = tuple(hello.get("telemetry_fields") or ())
    meta = {"server": {k: hello.get(k) for k in ("server", "version", "curve", "protocol")},
            "config": client.request("config"), "tables": {k: hello.get(k) for k in (
                "state_names", "fault_codes", "controller_names")},
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    rot = Rotation(out, rotate_mb * 1e6 if rotate_mb else None, rotate_s)
    files: list[str] = []
    w: McapWriter | None = None
    opened = 0.0
    lost_before = tlm.lost
    file_lost = 0
    t_end = None if seconds is None else time.monotonic() + seconds
    try:
        while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
            got = tlm.recv(0.1)
            if got is None or got[0] != "telemetry":
                continue
            if w is None or rot.due(w, opened):
                if w is not None:
                    w.close({"lost": file_lost})
                w = McapWriter(rot.next_path(), fields, {**meta, "part": len(files)}, flush_s)
                files.append(str(w.path))
                opened, file_lost = time.monotonic(), 0
                lost_at_open = tlm.lost
            w.write(got[1]["cols"])
            file_lost = tlm.lost - lost_at_open
    finally:
        if w is not None:
            w.close({"lost": file_lost})
    return {"files": files, "samples": tlm.received, "lost": tlm.lost - lost_before,
            "messages": tlm.messages}


def stop_on_signals() -> threading.Event:
    """An Event set by SIGINT/SIGTERM (the recorder then closes its file cleanly)."""
    ev = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: ev.set())
    return ev
