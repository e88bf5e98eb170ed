"""Child processes of the benchmarks and tests: the commands that start the two CLIs
with this interpreter (no PATH lookup: a venv's console scripts need not be on it), and
stopping one: a signal first (the child cleans up: valve null, files closed), a kill if
it does not exit in time."""

from __future__ import annotations

import signal
import subprocess
import sys

EHSS_RT = [sys.executable, "-c", "import sys; from ehss_rt.cli import main; sys.exit(main())"]
EHSS_HOST = [sys.executable, "-c",
             "import sys; from ehss_rt.host.cli import main; sys.exit(main())"]  # fmt: skip


def stop_process(p: subprocess.Popen[str], sig: int = signal.SIGTERM,
                 timeout: float = 15.0) -> tuple[str, str]:  # fmt: skip
    """Signal `p` (resumed first, in case it was stopped), wait up to `timeout` s, kill it
    otherwise; its remaining (stdout, stderr)."""
    if p.poll() is None:
        p.send_signal(signal.SIGCONT)
        p.send_signal(sig)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return out or "", err or ""
