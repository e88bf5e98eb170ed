"""The console lists the service's fault black-box files: a real `ehss-rt serve` with
``[blackbox] dir``, a real `ehss-host console --config` of that service's TOML, Debian's
Chromium. A drilled fault leaves a file; the page lists it (name, code, time, size) and
its link downloads exactly that file.

Screenshots: out/browser-tests/test_console_blackbox/*.png (EHSS_ARTEFACTS to move them).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from console_harness import ConsoleProcess, Service

from ehss_rt.blackbox import list_files

pytestmark = pytest.mark.slow

TIMEOUT_MS = 30_000  # the file appears post_s (1 s) after the fault; a loaded machine lags


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    d = tmp_path_factory.mktemp("blackbox-serve")
    svc = Service(d, f'\n[blackbox]\ndir = "{d / "blackbox"}"\npre_s = 1.0\npost_s = 0.5\n')
    svc.start()
    yield svc
    if svc.proc is not None:
        svc.stop()


@pytest.fixture(scope="module")
def console(service: Service, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    pytest.importorskip("starlette", reason="the 'console' extra is not installed")
    c = ConsoleProcess(service, tmp_path_factory.mktemp("bb-console") / "console.log",
                       "--config", str(service.config))
    yield c
    c.stop()


def test_a_fault_leaves_a_file_the_page_lists_and_downloads(
        browser_context: Any, console: Any, service: Service, artefacts: Path) -> None:
    from playwright.sync_api import expect

    page = browser_context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(console.url)
    expect(page.locator("#conn")).to_have_text("service connected", timeout=TIMEOUT_MS)
    expect(page.locator("#bb-state")).to_have_text("no fault recorded", timeout=TIMEOUT_MS)
    service.drill.write_text("out_of_range\n")
    item = page.locator("#blackbox li")
    expect(item).to_have_count(1, timeout=TIMEOUT_MS)
    expect(item).to_contain_text("out_of_range at 20", timeout=TIMEOUT_MS)  # ISO time, UTC
    expect(item).to_contain_text("KiB")
    page.screenshot(path=str(artefacts / "01-blackbox-listed.png"))
    files = list_files(service.dir / "blackbox")
    assert [f["code"] for f in files] == ["out_of_range"]
    on_disk = Path(files[0]["file"])
    link = item.locator("a")
    expect(link).to_have_text(on_disk.name)
    with page.expect_download(timeout=TIMEOUT_MS) as dl:
        link.click()
    assert Path(dl.value.path()).read_bytes() == on_disk.read_bytes()
    assert errors == []
    page.close()
