"""Shared test settings.

A test that cannot run here must say exactly why: use `pytest.skip(reason)` with the
missing piece named (e.g. "no vcan0: AF_CAN not supported by this kernel"). The CI
script prints the skip summary (-ra) and never counts a skip as a pass.

Retries: a test never reruns on a fault code. Where repeating is the documented model
of a part (a tool with no ready signal, such as candump binding its socket), the test
takes the `retries` fixture and counts each repeat with `retries.count(what)`; the
suite's summary prints the total ("retries: N"), so a run that needed them says so.
"""

from __future__ import annotations

import collections
import subprocess
from collections.abc import Iterator

import pytest
from ehss_drivers.netns import PrivateNetns
from netns_helpers import require_netns


class Retries:
    """Counts the bounded, documented repeats of a test session, by what was repeated."""

    def __init__(self) -> None:
        self.by_what: collections.Counter[str] = collections.Counter()
        self.by_test: collections.Counter[str] = collections.Counter()
        self.test = ""

    def count(self, what: str, n: int = 1) -> None:
        if n > 0:
            self.by_what[what] += n
            self.by_test[self.test] += n


_RETRIES = Retries()


@pytest.fixture
def retries(request: pytest.FixtureRequest) -> Retries:
    _RETRIES.test = request.node.nodeid
    return _RETRIES


@pytest.fixture
def netns() -> Iterator[PrivateNetns]:
    """A private network namespace with only `lo` (multicast routed to it), deleted after
    the test; its name is unique (pid + random), so tests in parallel never share one."""
    require_netns()
    with PrivateNetns("ehss-test") as ns:
        yield ns
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    assert ns.name not in r.stdout  # deleted


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    total = sum(_RETRIES.by_what.values())
    tr = terminalreporter
    tr.write_sep("-", f"retries: {total}")
    for what, n in sorted(_RETRIES.by_what.items()):
        tr.write_line(f"  {n} x {what}")
    for test, n in sorted(_RETRIES.by_test.items()):
        tr.write_line(f"  {n} in {test}")
