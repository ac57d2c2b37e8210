"""The report in a real browser: headless Debian chromium driven by playwright (never `playwright install`).

One browser for the module, one page load per report (the IMU chain's with its validation, the optical
chain's). Fails on any JavaScript console error or any request leaving the file (the report must open
offline); checks that every plot draws coloured pixels inside its own box (one full-page screenshot, cut
per plot), that the 3-D view draws, and that playing, pausing and scrubbing the animation work and change the
picture. Saves a screenshot (``IMUKIN_REPORT_SCREENSHOT=path`` keeps the IMU report's, e.g. docs/report.png).
Under CI a missing chromium or playwright is a failure (conftest.missing), never a skip.
"""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SHARED, missing, need, require

CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
TIMEOUT_MS = 300_000   # 2 cores shared with other work: drawing ~50 WebGL/SVG plots in software is slow
GAIT = SHARED / "gait2354"
VIEW_H = 900


def chromium_path() -> str:
    exe = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
    if exe is None:
        missing("Debian's chromium (apt-get install chromium; `make browser` does it)")
    return exe


def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)


def coloured(a: np.ndarray) -> int:
    """Pixels with a clear colour (max-min channel > 60): data, not grey axes or text."""
    return int(np.sum(a.max(axis=2) - a.min(axis=2) > 60))


def changed(x: np.ndarray, y: np.ndarray) -> int:
    return int(np.sum(np.abs(x - y).max(axis=2) > 40)) if x.shape == y.shape else x.size


@pytest.fixture(scope="module")
def browser():
    sync = require("playwright.sync_api")
    exe = chromium_path()
    with sync.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS, timeout=120_000)
        try:
            yield b
        finally:
            b.close()


class Opened:
    """A report loaded once in its own page: console errors and refused requests recorded from the start."""

    def __init__(self, browser, path: Path):
        self.errors, self.requests = [], []
        self.page = page = browser.new_page(viewport={"width": 1280, "height": VIEW_H})
        page.set_default_timeout(TIMEOUT_MS)
        page.on("console", lambda m: self.errors.append(f"console.{m.type}: {m.text}") if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        page.route("**/*", self._route)
        page.goto(path.as_uri(), wait_until="commit")
        page.wait_for_function("document.body && document.body.dataset.ready")
        assert page.evaluate("document.body.dataset.ready") == "1", self.errors

    def _route(self, r):   # offline: anything but the file itself is refused and recorded
        if r.request.url.startswith(("file:", "data:", "blob:")):
            r.continue_()
        else:
            self.requests.append(r.request.url)
            r.abort()

    def draw_all(self) -> list[str]:
        """Every figure drawn (not only those near the screen); their ids."""
        p = self.page
        p.evaluate("window.imukinReport.drawAll()")
        p.wait_for_function("window.imukinReport.figures.every(id => document.getElementById(id).dataset.drawn)")
        bad = p.evaluate("window.imukinReport.figures.filter(id => document.getElementById(id).dataset.drawn !== '1')")
        assert bad == [], bad
        return p.evaluate("window.imukinReport.figures")

    def blank_plots(self, ids: list[str]) -> list[str]:
        """Plots without coloured pixels in their own box. Viewport screenshots, scrolled so that each holds
        whole plots (a full-page capture resizes the window, and every responsive plot redraws)."""
        p = self.page
        boxes = dict(zip(ids, p.evaluate("ids => ids.map(id => { const r = document.getElementById(id)"
                                         ".getBoundingClientRect(); return [r.left + scrollX, r.top + scrollY,"
                                         " r.width, r.height]; })", ids)))
        vh = p.viewport_size["height"]
        todo, out = sorted(ids, key=lambda i: boxes[i][1]), []
        while todo:
            top = boxes[todo[0]][1]
            p.evaluate("y => window.scrollTo(0, y)", top)
            sy = p.evaluate("scrollY")   # the page's end may stop the scroll short
            shot = _rgb(p.screenshot())
            inside = [i for i in todo if boxes[i][1] >= sy - 0.5 and boxes[i][1] + boxes[i][3] <= sy + vh + 0.5]
            assert inside, f"{todo[0]} does not fit in the window"
            for i in inside:
                x, y, w, h = boxes[i]
                if coloured(shot[int(y - sy):int(y - sy + h), int(x):int(x + w)]) < 30:
                    out.append(i)
            todo = [i for i in todo if i not in inside]
        return out

    def view(self) -> np.ndarray:
        return _rgb(self.page.locator("#view3d").screenshot())

    def play_until(self, condition: str):
        p = self.page
        # force: a mouse click without waiting for two still animation frames (slow while the 3-D view redraws)
        p.click("#play", force=True)
        # paused by the page itself the moment the condition holds: a pause click from here can come seconds
        # later on a loaded machine, by when the animation has wrapped round into the standing second (a flake)
        p.wait_for_function(f"(() => {{ if (!({condition})) return false; if (window.imukinReport.playing) "
                            "document.getElementById('play').click(); return true; })()")
        assert not p.evaluate("window.imukinReport.playing")
        p.wait_for_function("!window.imukinReport.busy")

    def view_changes_from(self, before: np.ndarray) -> int:
        moved = 0
        for _ in range(60):   # software WebGL on a loaded machine: the new frame may take a while to show
            moved = changed(before, self.view())
            if moved > 200:
                break
            self.page.wait_for_timeout(500)
        return moved

    def close(self):
        self.page.close()
        assert self.errors == [], self.errors
        assert self.requests == [], f"the report asked the network for: {self.requests}"


@pytest.fixture(scope="module")
def imu_report(run_dir, tmp_path_factory) -> Path:
    """The run's report with the reference too (validation tables and Bland-Altman plots)."""
    from imukin.report import find_results, write_report
    inp = find_results(run_dir / "res")
    inp.reference = run_dir / "truth.mot"
    out = tmp_path_factory.mktemp("browser") / "report.html"
    write_report(inp, out)
    return out


@pytest.fixture(scope="module")
def optical_report(tmp_path_factory) -> Path:
    """`imukin opensim pipeline` on OpenSim's gait2354 walk1 (IK on its scaled subject01, two gaps cut and
    filled): the report it writes."""
    from imukin.apps.optical import OpticalSettings, run_optical_pipeline
    from imukin.io.markers import read_trc, write_trc
    d = tmp_path_factory.mktemp("optical")
    for f in ("subject01_simbody.osim", "subject01_Setup_IK.xml"):
        shutil.copy(need(GAIT / f), d / f)
    walk = read_trc(need(GAIT / "subject01_walk1.trc"))
    p = walk.positions_m.copy()
    p[60:70, walk.index("R.Thigh.Front")] = np.nan
    write_trc(walk.with_positions(p), d / "subject01_walk1.trc")
    res = run_optical_pipeline(OpticalSettings(ik_setup=d / "subject01_Setup_IK.xml"), d / "out")
    return Path(res.summary["report"])


def test_imu_report_renders_and_plays(browser, imu_report, tmp_path):
    r = Opened(browser, imu_report)
    try:
        page = r.page
        ids = r.draw_all()
        assert len(ids) >= 40 and "orientation-errors" in ids and "ba-knee_angle_r" in ids
        # the 3-D view: coloured IMU axes drawn; play past the standing second, pause, the picture has moved
        page.wait_for_timeout(500)   # the first WebGL frame composited
        before = r.view()
        assert coloured(before) > 200
        page.select_option("#speed", "2")
        x0 = page.evaluate("JSON.stringify(document.getElementById('view3d').data[0].x)")
        r.play_until("window.imukinReport.frame > window.imukinReport.frames / 2")   # past the 1 s standing
        # the animation moved the skeleton's data, and the picture follows
        assert page.evaluate("JSON.stringify(document.getElementById('view3d').data[0].x)") != x0
        moved = r.view_changes_from(before)
        if moved <= 200:
            # software WebGL under heavy load can leave the last composited frame on screen; a scrub redraws
            page.evaluate("(() => { const s = document.getElementById('scrub'); s.value = s.max;"
                          " s.dispatchEvent(new Event('input')); })()")
            page.wait_for_function("window.imukinReport.frame === window.imukinReport.frames - 1"
                                   " && !window.imukinReport.busy")
            moved = r.view_changes_from(before)
        assert moved > 200, f"the 3-D view did not change after playing and scrubbing ({moved} pixels)"
        frame = page.evaluate("window.imukinReport.frame")
        page.wait_for_timeout(300)
        assert page.evaluate("window.imukinReport.frame") == frame      # paused stays put
        page.evaluate("(() => { const s = document.getElementById('scrub'); s.value = 5;"
                      " s.dispatchEvent(new Event('input')); })()")
        page.wait_for_function("window.imukinReport.frame === 5")      # scrubbing moves to the chosen frame
        blank = r.blank_plots(ids)
        assert blank == [], f"plots without data pixels: {blank}"
        shot = tmp_path / "report.png"
        page.evaluate("window.scrollTo(0, 0)")
        page.screenshot(path=str(shot))
        if os.environ.get("IMUKIN_REPORT_SCREENSHOT"):
            shutil.copy(shot, os.environ["IMUKIN_REPORT_SCREENSHOT"])
    finally:
        r.close()


def test_optical_report_renders_and_plays(browser, optical_report):
    r = Opened(browser, optical_report)
    try:
        page = r.page
        ids = r.draw_all()
        assert "marker-errors" in ids and "angle-knee_angle_r" in ids and "orientation-errors" not in ids
        page.wait_for_timeout(500)
        before = r.view()
        assert coloured(before) > 100   # the orange model markers (no IMU frames on this model)
        page.select_option("#speed", "2")
        r.play_until("window.imukinReport.frame > window.imukinReport.frames / 3")
        moved = r.view_changes_from(before)
        assert moved > 200, f"the 3-D view did not change after playing ({moved} pixels)"
        blank = r.blank_plots(ids)
        assert blank == [], f"plots without data pixels: {blank}"
        assert page.locator("#gaps").inner_text().count("R.Thigh.Front") == 1
    finally:
        r.close()
