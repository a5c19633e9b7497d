"""The remote lab's page in a real headless Chromium (the system's /usr/bin/chromium, driven by
Playwright's Python package; never a browser of Playwright's own).

The page loads, draws the rig where the state says (the cart's pixels, by its colour),
a key moves the drawn cart the key's way, the download is a recording the project's
reader reads, two browsers see the same rig and only the operator drives it, and the page
fits a phone.  Without Chromium (or Playwright) these skip, except under CI=true, where
they fail: .ci/run installs Chromium.
"""

from __future__ import annotations

import os
import shutil
import time

import pytest

from web_server import Server, need_web

need_web()

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]


def _need_browser():
    missing = None
    if not (os.path.exists(CHROMIUM) or shutil.which("chromium")):
        missing = f"{CHROMIUM} is missing (apt-get install chromium; .ci/run installs it)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            missing = "Playwright's Python package is missing (pip install -e '.[test]')"
    if missing:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI: {missing}")
        pytest.skip(missing)


@pytest.fixture(scope="module")
def browser():
    _need_browser()
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM if os.path.exists(CHROMIUM) else shutil.which("chromium"),
                              headless=True, args=FLAGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def lab():
    server = Server("--virtual", "--grace", "0.5")
    yield server
    server.close()


def open_page(browser, url, **context_kw):
    ctx = browser.new_context(accept_downloads=True, **context_kw)
    page = ctx.new_page()
    t0 = time.monotonic()
    page.goto(url)
    page.wait_for_function("window.twin && window.twin.frames > 12", timeout=15000)
    return ctx, page, time.monotonic() - t0


def cart_centre(page) -> float:
    """The x pixel of the drawn cart's centre, found by its colour (viz.scene.CART) in the canvas."""
    return page.evaluate("""() => {
        const cv = document.getElementById('scene'), ctx = cv.getContext('2d');
        const d = ctx.getImageData(0, 0, cv.width, cv.height).data;
        let sx = 0, n = 0;
        for (let i = 0; i < d.length; i += 4)
            if (d[i] === 70 && d[i + 1] === 110 && d[i + 2] === 160) { sx += (i / 4) % cv.width; n++; }
        return n ? sx / n : -1;
    }""")


def test_the_page_loads_draws_the_rig_and_a_key_moves_the_cart(browser, lab):
    ctx, page, _ = open_page(browser, lab.url)
    try:
        timing = page.evaluate("() => { const t = performance.getEntriesByType('navigation')[0];"
                               " return t.loadEventEnd - t.startTime; }")
        assert 0 < timing < 1000  # ms: the page loads under a second
        assert page.evaluate("window.twin.role") == "operator"
        scale_px = float(page.evaluate("""() => { const g = window.twin.hello.geometry, cv = document.getElementById('scene');
            return sceneMap(g, cv.width, cv.height).scale; }"""))
        x0 = cart_centre(page)
        assert x0 == pytest.approx(page.evaluate("document.getElementById('scene').width") / 2, abs=2)
        page.keyboard.press("j")  # right, 50 ms
        page.wait_for_function("window.twin.state.x > 0.01", timeout=3000)
        page.wait_for_timeout(600)
        x1 = cart_centre(page)
        state_x = page.evaluate("window.twin.state.x")
        assert x1 > x0 + 5
        assert x1 - x0 == pytest.approx(state_x * scale_px, abs=2.5)  # drawn where the state says
        page.keyboard.press("f")  # left, 50 ms
        page.wait_for_function(f"window.twin.state.x < {state_x} - 0.005", timeout=3000)
        assert not page.evaluate("window.twin.errors.length"), page.evaluate("window.twin.errors")
    finally:
        ctx.close()


def test_the_download_is_a_recording_the_reader_reads(browser, lab, tmp_path):
    from pendulum_twin.data.recording import load_recording
    ctx, page, _ = open_page(browser, lab.url)
    try:
        page.click("#rec")
        page.wait_for_function("document.getElementById('rec').classList.contains('on')")
        page.click("#keys button:text-is('k')")  # right, 100 ms
        page.wait_for_timeout(1200)
        page.keyboard.press("c")
        page.wait_for_selector("#download:not([hidden])")
        with page.expect_download() as info:
            page.click("#download")
        path = tmp_path / "page.csv"
        info.value.save_as(path)
        rec = load_recording(path)
        assert len(rec.t) >= 40
        x_page = page.evaluate("window.twin.state.x")
        enc = page.evaluate("window.twin.state.encoder")
        assert x_page > 0.01 and enc < 0
        assert rec.encoder.min() <= enc + 1  # the file holds the motion the page showed
    finally:
        ctx.close()


def test_two_browsers_see_the_same_rig_and_only_the_operator_drives(browser, lab):
    ctx1, op, _ = open_page(browser, lab.url)
    rig = op.evaluate("window.twin.hello.rig")
    ctx2, viewer, _ = open_page(browser, lab.url + f"?rig={rig}")
    try:
        assert viewer.evaluate("window.twin.hello.rig") == rig
        assert viewer.evaluate("window.twin.role") == "viewer"
        assert viewer.is_disabled("#keys button:text-is('a')")
        viewer.keyboard.press("a")  # the keyboard is not disabled: the server refuses
        viewer.wait_for_function("window.twin.errors.some(e => e.includes('refused'))", timeout=3000)
        viewer.wait_for_timeout(400)
        assert abs(viewer.evaluate("window.twin.state.x")) < 1e-6
        op.keyboard.press(";")  # right, 200 ms
        op.wait_for_function("window.twin.state.x > 0.02", timeout=3000)
        op.wait_for_timeout(1500)  # at rest again
        seq = op.evaluate("window.twin.state.seq")
        viewer.wait_for_function(f"window.twin.state.seq >= {seq}", timeout=3000)
        assert viewer.evaluate("window.twin.state.x") == pytest.approx(op.evaluate("window.twin.state.x"), abs=1e-4)
        assert cart_centre(viewer) == pytest.approx(cart_centre(op), abs=1.5)
    finally:
        ctx2.close()
        ctx1.close()


def test_the_page_fits_a_phone(browser, lab, tmp_path):
    ctx, page, _ = open_page(browser, lab.url, viewport={"width": 390, "height": 844}, device_scale_factor=2,
                             is_mobile=True, has_touch=True)
    try:
        assert page.evaluate("document.documentElement.scrollWidth") <= 390  # no sideways scrolling
        box = page.locator("#scene").bounding_box()
        assert box["width"] >= 300 and box["x"] >= 0 and box["x"] + box["width"] <= 390
        for key in ("a", "s", "d", "f", ";", "l", "k", "j"):
            b = page.locator(f"#keys button:text-is('{key}')").bounding_box()
            assert b["x"] + b["width"] <= 390 and b["height"] >= 32 and b["width"] >= 32  # a thumb's size
        page.tap("#keys button:text-is('j')")
        page.wait_for_function("window.twin.state.x > 0.01", timeout=3000)
        shot = tmp_path / "phone.png"
        page.screenshot(path=str(shot), full_page=True)
        from PIL import Image
        im = Image.open(shot)
        assert im.size[0] == 780  # 390 css px at 2x
        assert len(im.convert("RGB").getcolors(1 << 20) or []) > 20  # drawn, not blank
    finally:
        ctx.close()
