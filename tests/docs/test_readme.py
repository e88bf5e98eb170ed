"""The README is a front door: short, the two Quick start commands that .ci/run relies
on, and links that lead somewhere in the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text()


def test_the_readme_is_at_most_200_lines():
    assert len(README.splitlines()) <= 200


def test_quick_start_has_the_two_commands():
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = section.split("```", 2)[1]
    assert [ln.strip() for ln in block.strip().splitlines()] == ["make demo", "make test"]
    assert "make test" in (ROOT / ".ci" / "run").read_text()


def test_every_link_of_the_readme_resolves_in_the_repository():
    links = re.findall(r"\]\(([^)]+)\)", README)
    assert links
    outside = [t for t in links if "://" in t]
    assert not outside, f"links outside the repository: {outside}"
    missing = [t for t in links if not (ROOT / t.split("#")[0]).exists()]
    assert not missing, f"README links to missing files: {missing}"
