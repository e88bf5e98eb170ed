"""The operator console in a real browser (Debian's Chromium, headless, via Playwright)
against a real `ehss-rt serve` on the simulated rig and a real `ehss-host console`.

In order, on one page: the plot's data advances; a command without the claim is refused;
a trajectory beyond the stroke is refused with the service's message; claim -> activate
-> load exp-sine -> start tracks with the page showing state and a small error; a fault
drilled in the rig shows its code and message, reset clears it; a recording downloads;
the service restarts and the page says so and shows live data again.

Screenshots: out/browser-tests/test_console_browser/*.png (EHSS_ARTEFACTS to move them).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from ehss_rt.host.recorded_run import Recording

pytestmark = pytest.mark.slow

TIMEOUT_MS = 20_000  # generous: a shared 2-core machine may stall for seconds


@pytest.fixture(scope="module")
def page(browser_context: Any, console: Any) -> Any:
    pg = browser_context.pages[0] if browser_context.pages else browser_context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(console.url)
    pg.errors = errors
    return pg


def stat(page: Any, expr: str) -> Any:
    return page.evaluate(f"() => window.consoleStats.{expr}")


def wait_js(page: Any, expr: str, timeout_ms: int = TIMEOUT_MS) -> None:
    page.wait_for_function(expr, timeout=timeout_ms)


def shot(page: Any, artefacts: Path, name: str) -> None:
    page.screenshot(path=str(artefacts / f"{name}.png"))


def test_page_shows_live_data(page: Any, artefacts: Path) -> None:
    from playwright.sync_api import expect

    expect(page.locator("#conn")).to_have_text("service connected", timeout=TIMEOUT_MS)
    wait_js(page, "() => window.consoleStats.t_last !== null && window.consoleStats.paints > 3")
    t1, p1 = stat(page, "t_last"), stat(page, "paints")
    wait_js(page, f"() => window.consoleStats.t_last > {t1} + 1.0")
    assert stat(page, "paints") > p1
    # the plot holds (close to) a full window of bins, two points (min, max) per bin
    assert stat(page, "bins") > 100
    expect(page.locator("#state")).to_have_text("inactive")
    shot(page, artefacts, "01-live")
    assert page.errors == []


def test_command_without_claim_is_refused(page: Any) -> None:
    from playwright.sync_api import expect

    page.click("#btn-activate")
    expect(page.locator("#msg-axis")).to_contain_text("not_claimed", timeout=TIMEOUT_MS)
    expect(page.locator("#state")).to_have_text("inactive")


def test_trajectory_beyond_the_stroke_shows_the_services_message(page: Any,
                                                                  artefacts: Path) -> None:
    from playwright.sync_api import expect

    page.click("#btn-claim")
    expect(page.locator("#msg-claim")).to_contain_text("ok", timeout=TIMEOUT_MS)
    expect(page.locator("#claim-holder")).to_have_text("you", timeout=TIMEOUT_MS)
    page.select_option("#sel-reference", "sine")
    page.fill("#ref-params", "amplitude=0.5 frequency=0.1")
    page.click("#btn-load")
    msg = page.locator("#msg-load")
    expect(msg).to_contain_text("trajectory_limits", timeout=TIMEOUT_MS)
    expect(msg).to_contain_text("stroke")  # the service's own words: which limit
    assert "err" in (msg.get_attribute("class") or "")
    shot(page, artefacts, "02-refused")


def test_run_exp_sine_from_the_page(page: Any, artefacts: Path) -> None:
    from playwright.sync_api import expect

    page.select_option("#sel-controller", "pid")
    page.click("#btn-select")
    expect(page.locator("#msg-controller")).to_contain_text("ok", timeout=TIMEOUT_MS)
    page.click("#btn-activate")
    expect(page.locator("#msg-axis")).to_contain_text("state active", timeout=TIMEOUT_MS)
    page.select_option("#sel-reference", "exp-sine")
    page.fill("#ref-params", "")
    page.check("#ref-approach")
    page.click("#btn-load")
    expect(page.locator("#msg-load")).to_contain_text("name exp-sine", timeout=TIMEOUT_MS)
    page.click("#btn-record")
    page.click("#btn-start")
    expect(page.locator("#msg-motion")).to_contain_text("t0", timeout=TIMEOUT_MS)
    expect(page.locator("#state")).to_have_text("active")
    expect(page.locator("#controller")).to_have_text("pid", timeout=TIMEOUT_MS)
    expect(page.locator("#reference")).to_contain_text("exp-sine", timeout=TIMEOUT_MS)
    # three periods of the 5 mm, 1 Hz sine after the approach: the error over the last
    # second, as the page shows it, stays well below the sine itself (an axis that did not
    # follow would show rms 3.5 mm, max 5 mm). PID lags by about 1 mm rms here, more when
    # the shared machine stalls the loop, so the bound leaves room for that.
    wait_js(page, "() => { const r = (window.consoleStats.snap.status || {}).reference || {};"
                  " return r.mode === 'trajectory' && r.t > 3.0; }")
    rms = float(page.inner_text("#err-rms"))
    peak = float(page.inner_text("#err-max"))
    assert 0.0 < rms < 2.0 and peak < 4.0, (rms, peak)
    shot(page, artefacts, "03-tracking")
    # the recording stops and is saved; its link downloads the CSV
    page.click("#btn-record-stop")
    expect(page.locator("#msg-record")).to_contain_text("saved console-", timeout=TIMEOUT_MS)
    link = page.locator("#recordings a").first
    with page.expect_download(timeout=TIMEOUT_MS) as dl:
        link.click()
    assert dl.value.suggested_filename.startswith("console-")
    rec = Recording.load(dl.value.path())
    assert rec.meta["format"] == "ehss-rt recording 1"
    assert rec.meta["config"]["loop"]["rate_hz"] == 1000.0
    seq = rec.cols["seq"]
    assert len(seq) > 2000 and seq[-1] - seq[0] + 1 == len(seq)  # > 2 s at 1 kHz, no gap


def test_fault_drill_shows_the_fault_and_reset_clears_it(page: Any, service: Any,
                                                         artefacts: Path) -> None:
    from playwright.sync_api import expect

    service.drill.write_text("out_of_range\n")
    fault = page.locator("#fault")
    expect(fault).to_contain_text("out_of_range:", timeout=TIMEOUT_MS)
    expect(page.locator("#state")).to_have_text("fault", timeout=TIMEOUT_MS)
    x = float(re.search(r"x=([-0-9.e]+) m", fault.inner_text()).group(1))  # type: ignore[union-attr]
    assert abs(x - 0.5) < 0.01  # the message names the bad position (x + 0.5 m)
    shot(page, artefacts, "04-fault")
    page.click("#btn-activate")  # refused while latched, with the service's reason
    expect(page.locator("#msg-axis")).to_contain_text("faulted", timeout=TIMEOUT_MS)
    page.click("#btn-reset")
    expect(page.locator("#msg-reset")).to_contain_text("ok", timeout=TIMEOUT_MS)
    expect(fault).to_have_text("none", timeout=TIMEOUT_MS)
    expect(page.locator("#state")).to_have_text("inactive", timeout=TIMEOUT_MS)


def test_service_restart_is_shown_and_the_page_recovers(page: Any, service: Any,
                                                        artefacts: Path) -> None:
    from playwright.sync_api import expect

    resets = stat(page, "resets")
    service.stop()
    banner = page.locator("#banner")
    expect(banner).to_contain_text("service not answering", timeout=TIMEOUT_MS)
    expect(page.locator("#conn")).to_have_text("service lost")
    shot(page, artefacts, "05-service-lost")
    service.start()
    expect(page.locator("#conn")).to_have_text("service connected", timeout=TIMEOUT_MS)
    expect(page.locator("#events")).to_contain_text("service back (restarted)",
                                                    timeout=TIMEOUT_MS)
    expect(page.locator("#events")).to_contain_text("claim lost")
    expect(page.locator("#claim-holder")).to_have_text("nobody", timeout=TIMEOUT_MS)
    # the plot starts again on the new service's loop time, and advances
    wait_js(page, f"() => window.consoleStats.resets > {resets} && "
                  "window.consoleStats.t_last !== null")
    t1 = stat(page, "t_last")
    wait_js(page, f"() => window.consoleStats.t_last > {t1} + 0.5")
    shot(page, artefacts, "06-reconnected")
    assert page.errors == []
