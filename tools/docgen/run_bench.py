"""Run one benchmark or study that prints a JSON object and store it for the results pages.

    python tools/docgen/run_bench.py [--note TEXT] NAME -- ehss-rt bench loop --seconds 20 --json

writes docs/results/data/NAME.json: the command, the UTC date, the commit, the machine
(CPU, cores, kernel, Python, load average before and after) and the command's JSON
output, which tools/docgen/results.py turns into the page results/NAME.md.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "results" / "data"


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short=10", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--", "src",
                                "drivers", "sim_backend", "bench"],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ("+local changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, object]:
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "load_average": list(os.getloadavg()),
    }


def parse_json_output(text: str) -> object:
    """The command's JSON object: the whole output, or its last line that parses."""
    text = text.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        start = text.find("{")
        if start < 0:
            raise
        return json.loads(text[start:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("name", help="the results page this feeds (docs/results/data/NAME.json)")
    ap.add_argument("--note", default="", help="what the reader should know about this run")
    ap.add_argument("--json-file", help="the command writes its JSON to this file, not stdout")
    ap.add_argument("cmd", nargs=argparse.REMAINDER, help="-- then the command")
    args = ap.parse_args(argv)
    cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
    if not cmd:
        ap.error("no command")
    before = machine()
    commit = _commit()  # the tree the command runs, taken before it starts
    started = dt.datetime.now(dt.UTC)
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-4000:])
        print(f"run_bench: {shlex.join(cmd)} exited {proc.returncode}", file=sys.stderr)
        return 1
    raw = Path(args.json_file).read_text() if args.json_file else proc.stdout
    result = parse_json_output(raw)
    after = machine()
    shown = [c.replace(".venv/bin/", "") for c in cmd]
    if shown[:1] == ["timeout"]:  # the wrapper's time limit is not part of the command
        shown = shown[2:]
    envelope = {
        "name": args.name,
        "command": shlex.join(shown),
        "date": started.strftime("%Y-%m-%d %H:%M UTC"),
        "wall_s": round(wall, 1),
        "commit": commit,
        "machine": {**before, "load_average_after": after["load_average"]},
        "exit_status": proc.returncode,
        "note": args.note,
        "result": result,
    }
    DATA.mkdir(parents=True, exist_ok=True)
    out = DATA / f"{args.name}.json"
    out.write_text(json.dumps(envelope, indent=1, sort_keys=False) + "\n")
    print(f"run_bench: {out} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
