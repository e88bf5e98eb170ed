"""The repository speaks of itself alone: no tracked file refers to the reference folder
outside it, to an issue number or to a working session, and none but the results pages
refers to a dated run. History belongs in CHANGELOG.md; dated measurements belong on the
results pages (docs/results/ and the fragments tools/docgen/ lays into them), which
state the command and the date of each run."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HISTORY = "CHANGELOG.md"
RESULTS = ("docs/results/", "tools/docgen/carried/", "tools/docgen/notes/")  # dated runs
MONTH = r"(?:Jan|Feb|Mar|Apr|May|Jun|Jul|Aug|Sep|Oct|Nov|Dec)[a-z]*\.?"
RULES = {
    "the reference folder outside the repository": re.compile(r"\.\./shared\b|/work/shared\b"),
    "an issue number": re.compile(r"\bissues?\s*#?\s*\d+[a-z]?\b", re.I),
    "a working session": re.compile(
        r"\b(?:the|this|last|previous|earlier|another|a later|the next) sessions?\b", re.I),
    "a dated run": re.compile(rf"\b\d{{1,2}} {MONTH} 20\d\d\b|\b{MONTH} \d{{1,2}},? 20\d\d\b"
                              r"|\b20\d\d-[01]\d-[0-3]\d\b"),
}


def _tracked() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout (or no git): the tracked files cannot be listed")
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True,
                         check=True).stdout.decode()
    return [p for p in out.split("\0") if p]


def _text(path: Path) -> str | None:
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if b"\0" in data[:4096]:
        return None  # binary
    return data.decode("utf-8", errors="replace")


def test_no_tracked_file_refers_to_history_outside_the_changelog_and_results():
    hits = []
    this = Path(__file__).resolve().relative_to(ROOT).as_posix()  # its rules' own examples
    for rel in _tracked():
        if rel in (HISTORY, this):
            continue
        text = _text(ROOT / rel)
        if text is None:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            for what, rule in RULES.items():
                if what == "a dated run" and rel.startswith(RESULTS):
                    continue  # a results page states the date of each run
                m = rule.search(line)
                if m:
                    hits.append(f"{rel}:{n}: {what}: {m.group(0)!r}")
    assert not hits, "history outside CHANGELOG.md and the results pages:\n" + "\n".join(hits)


@pytest.mark.parametrize(("line", "what"), [
    ("see " + ".." + "/shared/notes/timing.md", "the reference folder outside the repository"),
    ("the fix of Issue 9b", "an issue number"),
    ("measured in the last session", "a working session"),
    ("re-run on 15 Dec 2026 at a load of 4", "a dated run"),
    ("made on 2026-12-15", "a dated run"),
])
def test_each_rule_catches_its_kind(line, what):
    assert RULES[what].search(line)


@pytest.mark.parametrize("line", [
    "a CURVE handshake that fails gets no session and no reply",
    "issues a SYNC every period",
    "period 2026 of the run",
])
def test_the_rules_leave_ordinary_words_alone(line):
    assert not any(rule.search(line) for rule in RULES.values())
