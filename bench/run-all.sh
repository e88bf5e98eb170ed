#!/usr/bin/env bash
# Runs every benchmark of the project once, side by side on this machine, and writes
# their JSON objects to DIR (default out/bench) plus one combined bench.json.
# Usage: bash bench/run-all.sh [SECONDS] [DIR]     (SECONDS per timed benchmark, default 60)
# These machines are shared and noisy: compare only figures from one run; each benchmark
# measures its own baseline (timing floor, raw echo, idle channel) in the same run.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
dir=${2:-out/bench}
mkdir -p "$dir"
make -s venv
bin=.venv/bin
run() {  # name, command...
  local name=$1; shift
  echo "bench: $name: $*" >&2
  "$@" > "$dir/$name.json"
}
run compare     "$bin/ehss-rt" compare --suite all --json
run controllers "$bin/ehss-rt" bench controllers --seconds 5 --json
run loop        "$bin/ehss-rt" bench loop --seconds "$secs" --json
run loop-rt     "$bin/ehss-rt" bench loop --seconds "$secs" --sched-fifo 50 --cpu 1 --json
run can         "$bin/ehss-rt" bench can --seconds "$secs" --json
run can-rt      "$bin/ehss-rt" bench can --seconds "$secs" --sched-fifo 50 --json
run channel     "$bin/ehss-rt" bench channel --seconds "$((secs / 3))" --json
run console     "$bin/python" bench/console_bench.py --seconds "$secs" --json
"$bin/python" - "$dir" <<'PY'
import json, pathlib, sys
d = pathlib.Path(sys.argv[1])
out = {p.stem: json.loads(p.read_text()) for p in sorted(d.glob("*.json")) if p.stem != "bench"}
(d / "bench.json").write_text(json.dumps(out, indent=1))
print(json.dumps(out))
PY
