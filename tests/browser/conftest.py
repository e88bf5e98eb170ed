"""Real parts for the console tests: a real `ehss-rt serve` on the simulated rig, a real
`ehss-host console` process (console_harness.py), and Debian's Chromium driven by
Playwright.

No browser (or no Playwright): the tests skip saying which; under CI=true that is a
failure, as the vcan suite fails when its VM cannot provide vcan0.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from console_harness import CHROMIUM, CHROMIUM_ARGS, ConsoleProcess, Service, missing


@pytest.fixture(scope="module")
def artefacts(request: pytest.FixtureRequest) -> Path:
    """Screenshots go to out/browser-tests/<module>/ (kept after the run; CI artefacts)."""
    root = Path(os.environ.get("EHSS_ARTEFACTS", "out/browser-tests"))
    d = root / request.module.__name__.rsplit(".", 1)[-1]
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    return d


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    svc = Service(tmp_path_factory.mktemp("console-serve"))
    svc.start()
    yield svc
    if svc.proc is not None:
        svc.stop()


@pytest.fixture(scope="module")
def console(service: Service, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ConsoleProcess]:
    pytest.importorskip("starlette", reason="the 'console' extra is not installed")
    c = ConsoleProcess(service, tmp_path_factory.mktemp("console") / "console.log")
    yield c
    c.stop()


@pytest.fixture(scope="module")
def browser_context(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        missing("Playwright for Python is not installed (pip install -e '.[browser]')")
    if not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK)):
        missing(f"no browser at {CHROMIUM} (Debian package chromium; or set EHSS_CHROMIUM)")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=CHROMIUM,
            args=CHROMIUM_ARGS, headless=True, viewport={"width": 1400, "height": 1000},
            accept_downloads=True)
        yield ctx
        ctx.close()
