"""The platform's wake-up floor: one thread sleeping 1 ms for N seconds (run it under
`chrt -f 60` to see what a real-time thread with nothing else in its process gets).
Prints the gaps between wake-ups: p50, p99, max and how many exceed 5 ms and 20 ms.

    chrt -f 60 .venv/bin/python bench/fifo_floor.py 30
"""

from __future__ import annotations

import json
import sys
import time


def main(seconds: float) -> dict[str, float]:
    gaps = []
    t = time.monotonic()
    end = t + seconds
    while t < end:
        time.sleep(0.001)
        now = time.monotonic()
        gaps.append(now - t)
        t = now
    gaps.sort()
    n = len(gaps)
    return {"seconds": seconds, "wakeups": n, "p50_ms": round(gaps[n // 2] * 1e3, 3),
            "p99_ms": round(gaps[int(n * 0.99)] * 1e3, 3), "max_ms": round(gaps[-1] * 1e3, 1),
            "over_5ms": sum(g > 0.005 for g in gaps), "over_20ms": sum(g > 0.02 for g in gaps)}


if __name__ == "__main__":
    print(json.dumps(main(float(sys.argv[1]) if len(sys.argv) > 1 else 30.0)))
