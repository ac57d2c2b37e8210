"""The report in a real browser: headless Debian chromium driven by playwright (never `playwright install`).

Fails on any JavaScript console error or any request leaving the file (the report must open offline);
checks that every plot and the 3-D view draw coloured pixels, and that playing the animation changes the
3-D view. Saves a screenshot (``IMUKIN_REPORT_SCREENSHOT=path`` keeps one, e.g. docs/report.png).
Under CI a missing chromium or playwright is a failure (conftest.missing), never a skip.
"""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import missing, require

CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
TIMEOUT_MS = 300_000   # 2 cores shared with other work: drawing ~50 WebGL/SVG plots in software is slow


def chromium_path() -> str:
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    if exe is None:
        missing("Debian's chromium (apt-get install chromium; `make browser` does it)")
    return exe


def coloured(png: bytes) -> int:
    """Pixels of a screenshot with a clear colour (max-min channel > 60): data, not grey axes or text."""
    from PIL import Image
    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    return int(np.sum(a.max(axis=2) - a.min(axis=2) > 60))


def changed(a: bytes, b: bytes) -> int:
    from PIL import Image
    x = np.asarray(Image.open(io.BytesIO(a)).convert("RGB"), dtype=int)
    y = np.asarray(Image.open(io.BytesIO(b)).convert("RGB"), dtype=int)
    return int(np.sum(np.abs(x - y).max(axis=2) > 40)) if x.shape == y.shape else x.size


@pytest.fixture(scope="module")
def report_file(run_dir, tmp_path_factory) -> Path:
    """The run's report with the reference too (validation tables and Bland-Altman plots)."""
    from imukin.report import ReportInputs, find_results, write_report
    inp = find_results(run_dir / "res")
    inp.reference = run_dir / "truth.mot"
    out = tmp_path_factory.mktemp("browser") / "report.html"
    write_report(inp, out)
    return out


def test_report_renders_and_plays_in_chromium(report_file, tmp_path):
    sync = require("playwright.sync_api")
    exe = chromium_path()
    errors, requests = [], []
    with sync.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, timeout=120_000)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(TIMEOUT_MS)
            page.on("console", lambda m: errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))

            def route(r):   # offline: anything but the file itself is refused and recorded
                if r.request.url.startswith(("file:", "data:", "blob:")):
                    r.continue_()
                else:
                    requests.append(r.request.url)
                    r.abort()
            page.route("**/*", route)
            page.goto(report_file.as_uri(), wait_until="commit", timeout=TIMEOUT_MS)
            page.wait_for_function("document.body && document.body.dataset.ready", timeout=TIMEOUT_MS)
            assert page.evaluate("document.body.dataset.ready") == "1", errors
            ids = page.evaluate("window.imukinReport.figures")
            assert len(ids) >= 40 and "orientation-errors" in ids and "ba-knee_angle_r" in ids
            page.evaluate("window.imukinReport.drawAll()")
            page.wait_for_function("window.imukinReport.figures.every(id => document.getElementById(id)"
                                   ".dataset.drawn)", timeout=TIMEOUT_MS)
            bad = page.evaluate("window.imukinReport.figures.filter(id => document.getElementById(id)"
                                ".dataset.drawn !== '1')")
            assert bad == [], bad
            # the 3-D view: coloured IMU axes drawn; play, pause, and the picture has moved
            view = page.locator("#view3d")
            page.wait_for_timeout(1000)   # the first WebGL frame composited
            before = view.screenshot()
            assert coloured(before) > 200
            page.select_option("#speed", "2")
            page.click("#play")   # past the standing second, into the walking
            page.wait_for_function("window.imukinReport.frame > window.imukinReport.frames / 2", timeout=TIMEOUT_MS)
            page.click("#play")   # pause
            page.wait_for_function("!window.imukinReport.busy", timeout=TIMEOUT_MS)
            moved = 0
            for _ in range(60):   # software WebGL on a loaded machine: the new frame may take a while to show
                page.wait_for_timeout(500)
                moved = changed(before, view.screenshot())
                if moved > 200:
                    break
            assert moved > 200, f"the 3-D view did not change after playing ({moved} pixels)"
            frame = page.evaluate("window.imukinReport.frame")
            page.wait_for_timeout(500)
            assert page.evaluate("window.imukinReport.frame") == frame      # paused stays put
            # scrubbing moves to the chosen frame
            page.evaluate(
                "(() => { const s = document.getElementById('scrub'); s.value = 5;"
                " s.dispatchEvent(new Event('input')); })()")
            page.wait_for_function("window.imukinReport.frame === 5", timeout=TIMEOUT_MS)
            # every plot: coloured pixels inside its own box (an element screenshot scrolls it into view)
            blank = [fid for fid in ids if coloured(page.locator(f"#{fid}").screenshot(animations="disabled")) < 30]
            assert blank == [], f"plots without data pixels: {blank}"
            shot = tmp_path / "report.png"
            page.evaluate("window.scrollTo(0, 0)")
            page.screenshot(path=str(shot))
            if os.environ.get("IMUKIN_REPORT_SCREENSHOT"):
                shutil.copy(shot, os.environ["IMUKIN_REPORT_SCREENSHOT"])
        finally:
            browser.close()
    assert errors == [], errors
    assert requests == [], f"the report asked the network for: {requests}"
