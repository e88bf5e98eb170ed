"""One writer per value the period reads: each of these attributes is assigned only by its
owner's methods (`self.u_last = ...` in Supervisor); every other module reads it or calls
those methods. An AST scan of the packages, so a new `svc.sup.u_last = ...` anywhere
fails. Another class's own attribute of the same name (`self.fault_code` in an
emulator) is that class's value, not the owner's, and is not counted."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import ehss_drivers
import ehss_sim
import pytest

import ehss_rt

ROOTS = [Path(p.__file__).parent for p in (ehss_rt, ehss_drivers, ehss_sim)]

# attribute -> (the module and class that owns it)
OWNERS = {
    "u_last": ("ehss_rt/supervisor.py", "Supervisor"),
    "hb_last": ("ehss_rt/supervisor.py", "Supervisor"),
    "hb_timeout": ("ehss_rt/supervisor.py", "Supervisor"),
    "rig_errors": ("ehss_rt/supervisor.py", "Supervisor"),
    "holding": ("ehss_rt/supervisor.py", "Supervisor"),
    "x_hold": ("ehss_rt/supervisor.py", "Supervisor"),
    "fault_code": ("ehss_rt/supervisor.py", "Supervisor"),
    "loaded": ("ehss_rt/reference/selector.py", "ReferenceSelector"),
}


def _targets(node: ast.AST) -> list[ast.expr]:
    if isinstance(node, ast.Assign):
        found = list(node.targets)
    elif isinstance(node, ast.AugAssign | ast.AnnAssign):
        found = [node.target]
    else:
        return []
    flat: list[ast.expr] = []
    while found:
        t = found.pop()
        if isinstance(t, ast.Tuple | ast.List):
            found.extend(t.elts)
        else:
            flat.append(t)
    return flat


@functools.cache
def _writes() -> tuple[tuple[str, str, str, int, bool], ...]:
    """(attribute, module, innermost enclosing class or '', line, on `self`) of every
    assignment to one of OWNERS' attributes."""
    out = []
    for root in ROOTS:
        for f in sorted(root.rglob("*.py")):
            rel = f"{root.name}/{f.relative_to(root).as_posix()}"
            tree = ast.parse(f.read_text(encoding="utf-8"))
            owner_of: dict[ast.AST, str] = {}
            for cls in (n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)):
                for node in ast.walk(cls):  # nested classes come later: innermost wins
                    owner_of[node] = cls.name
            for node in ast.walk(tree):
                for t in _targets(node):
                    if isinstance(t, ast.Attribute) and t.attr in OWNERS:
                        on_self = isinstance(t.value, ast.Name) and t.value.id == "self"
                        out.append((t.attr, rel, owner_of.get(node, ""), node.lineno, on_self))
    return tuple(out)


def test_the_scan_sees_the_owners_writes() -> None:
    """The scan finds each owner's own assignments (so an empty result means something)."""
    seen = {(a, mod, cls) for a, mod, cls, _, on_self in _writes() if on_self}
    for attr, (mod, cls) in OWNERS.items():
        assert (attr, mod, cls) in seen, attr


@pytest.mark.parametrize("attr", sorted(OWNERS))
def test_only_the_owner_writes(attr: str) -> None:
    mod, cls = OWNERS[attr]
    others = [f"{m}:{line} (in {c or 'module code'})" for a, m, c, line, on_self in _writes()
              if a == attr and not on_self]
    assert not others, f"{attr} is {cls}'s ({mod}); also assigned at: {others}"
