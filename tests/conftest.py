"""Shared test settings.

A test that cannot run here must say exactly why: use `pytest.skip(reason)` with the
missing piece named (e.g. "no vcan0: AF_CAN not supported by this kernel"). The CI
script prints the skip summary (-ra) and never counts a skip as a pass.

Retries: a test never reruns on a fault code; it waits, bounded, for a part's readiness
condition (candump bound: tests/vcan/helpers_can.wait_bound). Where repeating is truly
the documented model of a part, the test takes the `retries` fixture and counts each
repeat with `retries.count(what)`; the suite's summary prints the total ("retries: N"),
so a run that needed them says so. No test needs one today.

Parallel runs (pytest-xdist, `make test-fast`/`test-host`): every test is independent:
its own network namespace (`netns`), ports from the OS, tmp dirs.
"""

from __future__ import annotations

import collections
import os
import subprocess
from collections.abc import Iterator

import pytest
from ehss_drivers.netns import PrivateNetns
from hypothesis import settings
from netns_helpers import require_netns

# As the `ehss-rt` CLI sets it (ehss_rt/cli/__init__.py), for the tests that fit in this
# process and the xdist workers started after this: OpenBLAS's own threads on a loaded
# 2-core machine made each SVD of the fit 20x slower.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# Hypothesis' per-example deadline (200 ms) is a timed assert: at load ~16 one example of
# a codec round trip took 1.3 s and failed as DeadlineExceeded/Flaky. The property tests
# assert function; their speed is not under test.
settings.register_profile("ehss", deadline=None)
settings.load_profile("ehss")


class Retries:
    """The bounded, documented repeats of one test, by what was repeated. They travel
    with the test's reports (user_properties), so the summary adds them up in the
    process that prints it, also with pytest-xdist workers."""

    def __init__(self, node: pytest.Item) -> None:
        self.node = node

    def count(self, what: str, n: int = 1) -> None:
        if n > 0:
            self.node.user_properties.append(("retries", (what, n)))


_BY_WHAT: collections.Counter[str] = collections.Counter()
_BY_TEST: collections.Counter[str] = collections.Counter()


@pytest.fixture
def retries(request: pytest.FixtureRequest) -> Retries:
    return Retries(request.node)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.when != "teardown":  # the last report of a test carries all its counts
        return
    for key, value in report.user_properties:
        if key == "retries":
            what, n = value
            _BY_WHAT[what] += n
            _BY_TEST[report.nodeid] += n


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
    if hasattr(terminalreporter.config, "workerinput"):  # an xdist worker: the controller
        return
    tr = terminalreporter
    tr.write_sep("-", f"retries: {sum(_BY_WHAT.values())}")
    for what, n in sorted(_BY_WHAT.items()):
        tr.write_line(f"  {n} x {what}")
    for test, n in sorted(_BY_TEST.items()):
        tr.write_line(f"  {n} in {test}")


# The longest tests (wall time, measured with `make test-host`'s --durations), started
# first: the Makefile's --dist loadscope hands whole modules to the worker that runs
# dry, in this order (--no-loadscope-reorder), so the last modules left are short ones
# and no worker waits idle on one long test that was handed out last. Node-id prefixes,
# longest first; the other `slow` tests follow (not those of the vcan suite, which runs
# in one process in its VM), then the rest in collection order.
LONGEST_FIRST = (
    "tests/integration/test_bench_fuzz_soak.py::test_soak",
    "tests/integration/test_commissioning_walkthrough.py::test_walkthrough_on_the_can_rig",
    "tests/integration/test_bench_fuzz_soak.py",
    "tests/integration/test_bench_faults_can.py",
    "tests/integration/test_bench_faults.py::test_quick_fault_matrix",
    "tests/integration/test_canopen_personalities_netns.py",
    "tests/integration/test_bench_fuzz_can.py",
    "tests/integration/test_commissioning_walkthrough.py",
    "tests/integration/test_canopen_netns.py::test_a_killed_service",
    "tests/integration/test_commission_can.py",
    "tests/integration/test_host_operator.py::test_a_lost_service",
    "tests/integration/test_can_netns.py",
    "tests/integration/test_canopen_netns.py",
    "tests/integration/test_robust_tuning.py::test_commissioned_vs_robust",
    "tests/integration/test_robustness.py::test_study_json",
    "tests/integration/test_identify_can.py",
)


def _start_rank(item: pytest.Item) -> int:
    for i, prefix in enumerate(LONGEST_FIRST):
        if item.nodeid.startswith(prefix):
            return i
    first = item.get_closest_marker("slow") and not item.get_closest_marker("vcan")
    return len(LONGEST_FIRST) + (0 if first else 1)  # the VM's suite keeps its order


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    items.sort(key=_start_rank)  # stable: collection order within a rank
