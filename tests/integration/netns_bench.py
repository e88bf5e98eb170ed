"""Running an `ehss-rt bench ...` whose CAN side needs a private network namespace, as a
real process: skipped (with the reason) where none can be made, its JSON otherwise."""

from __future__ import annotations

import json
import subprocess
from typing import Any

from netns_helpers import require_netns

from ehss_rt.procs import EHSS_RT


def run_bench(args: list[str], timeout: float) -> Any:
    require_netns()
    r = subprocess.run([*EHSS_RT, "bench", *args, "--json"], capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)
