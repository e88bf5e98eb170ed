"""The Rig contract, read from the drivers' source: a backend reports each period's
freshness and its device conditions; limits, timing and freshness judgement are the
supervisor's. So no driver module imports the supervisor (the drivers' own stale
limits and settled counters went with that import)."""

from __future__ import annotations

import ast
from pathlib import Path

DRIVERS = Path(__file__).resolve().parents[2] / "drivers" / "ehss_drivers"


def test_no_driver_imports_the_supervisor() -> None:
    offenders = []
    files = sorted(DRIVERS.glob("*.py"))
    assert len(files) > 5, files
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module == "ehss_rt.supervisor":
                offenders.append(f"{path.name}: from ehss_rt.supervisor import ...")
            elif isinstance(node, ast.Import) and any(
                    a.name == "ehss_rt.supervisor" for a in node.names):
                offenders.append(f"{path.name}: import ehss_rt.supervisor")
    assert offenders == []
