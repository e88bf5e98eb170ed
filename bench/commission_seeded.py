"""The checks procedure against seeded faults over sampled plants: how often each fault
is caught by the step that owns it, with its fix (docs/commissioning.md, "Measured").

    python bench/commission_seeded.py --seeds 10 --json out/commission_seeded.json
    python bench/commission_seeded.py --seeds 10 --can --json out/commission_seeded_can.json

SIL: the lock-step simulated rig in this process. --can: the CAN rig emulator in its own
process and `ehss-rt commission check` in another, udp_multicast in a private network
namespace (as tests/integration/test_commission_can.py; needs `ip netns`). Plants:
ehss_sim.commission.draw_plant(seed), seed = 1..N. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

# case -> (rig frame overlay, [rig.options] overlay (CAN only), plant overlay (SIL only),
#          the step that must fail, what its fix must say); None: a correct rig
CASES: dict[str, tuple[dict[str, Any], dict[str, Any], dict[str, Any], str | None, str]] = {
    "correct": ({}, {}, {}, None, ""),
    "wrong position sign": ({"position_sign": -1}, {}, {}, "valve polarity",
                            "position_sign = 1"),
    "wrong valve polarity": ({"valve_polarity": -1}, {}, {}, "valve polarity",
                             "valve_polarity = 1"),
    "wrong valve scale": ({}, {"u_full_scale": 4.0}, {"Ksv": 1.5e-6}, "valve scale",
                          "u_full_scale"),
}  # fmt: skip


def _verdict(steps: list[dict[str, Any]], step: str | None, fix: str) -> bool:
    failed = [s for s in steps if s["status"] == "FAIL"]
    if step is None:
        return not failed
    return len(failed) == 1 and failed[0]["name"] == step and (fix in failed[0]["fix"]
                                                              or "Ksv" in failed[0]["fix"])


def run_sil(seeds: list[int], cases: list[str]) -> dict[str, Any]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "integration"))
    from test_commission_check import _config, _run

    out: dict[str, Any] = {}
    for case in cases:
        frame, _opts, plant, step, fix = CASES[case]
        ok = []
        for seed in seeds:
            steps = [s.as_dict() for s in _run(_config(seed, frame, plant))]
            ok.append(_verdict(steps, step, fix))
        out[case] = {"caught" if step else "passed": sum(ok), "of": len(seeds)}
        print(f"sil {case}: {sum(ok)}/{len(seeds)}", file=sys.stderr, flush=True)
    return out


def run_can(seeds: list[int], cases: list[str], tmp: Path) -> dict[str, Any]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "integration"))
    from ehss_drivers.netns import PrivateNetns, netns_unavailable_reason
    from test_commission_can import check_over_can

    reason = netns_unavailable_reason()
    if reason is not None:
        raise SystemExit(f"no private network namespace: {reason}")
    out: dict[str, Any] = {}
    with PrivateNetns("ehss-bench-cm") as ns:
        for case in cases:
            frame, opts, _plant, step, fix = CASES[case]
            ok = []
            for seed in seeds:
                d = tmp / f"{case.replace(' ', '_')}-{seed}"
                d.mkdir(parents=True, exist_ok=True)
                _, rep, _ = check_over_can(ns, d, seed, frame or None, opts or None)
                ok.append(bool(rep) and _verdict(rep["steps"], step, fix))
            out[case] = {"caught" if step else "passed": sum(ok), "of": len(seeds)}
            print(f"can {case}: {sum(ok)}/{len(seeds)}", file=sys.stderr, flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--can", action="store_true", help="over the CAN rig emulator")
    ap.add_argument("--tmp", default="out/commission_seeded", help="configs for --can")
    ap.add_argument("--cases", default=",".join(CASES), help="comma list of: " + ", ".join(CASES))
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    seeds = list(range(1, a.seeds + 1))
    t0 = time.perf_counter()
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad:
        raise SystemExit(f"--cases: unknown {bad}; known: {list(CASES)}")
    res = run_can(seeds, cases, Path(a.tmp)) if a.can else run_sil(seeds, cases)
    data = {"command": "python " + " ".join(sys.argv), "backend": "can" if a.can else "sim",
            "seeds": seeds, "cases": res, "wall_s": time.perf_counter() - t0}  # fmt: skip
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(data, indent=1))
    print(json.dumps(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
