"""The viewer in a real headless Chromium: scene drawn, panel present, controls work, offline.

Chromium (Debian's ``chromium``; ``.ci/run`` installs it) runs under ``timeout``
with networking confined to 127.0.0.1 (flags in ``viz/_chromium.py``); the
DevTools protocol records every request the page makes.
"""

from __future__ import annotations

import io
import os
import time

import numpy as np
import pytest
from PIL import Image

from viz._chromium import Chromium, find_chromium
from viz.live import LiveViewer
from viz.synthetic import synthetic_frames
from viz.viewer import ReplayViewer

# .ci/run sets CADET_REQUIRE_BROWSER=1: there a missing chromium fails these tests
# instead of skipping them (a CI that cannot install it must not pass without them)
REQUIRED = os.environ.get("CADET_REQUIRE_BROWSER") == "1"
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(
        find_chromium() is None and not REQUIRED,
        reason="chromium not installed (apt-get install chromium)",
    ),
]

CANVAS_RECT = """(() => { const c = [...document.querySelectorAll('canvas')]
  .map(e => e.getBoundingClientRect()).filter(r => r.width > 300 && r.height > 300);
  return c.length ? [c[0].x, c[0].y, c[0].width, c[0].height] : null; })()"""
PANEL_LEFT = """(() => { const e = document.querySelector('#cadet-status');
  let n = e; for (let i = 0; i < 30 && n; i++, n = n.parentElement) {
    const r = n.getBoundingClientRect(); if (r.width > 250) return r.x; }
  return null; })()"""


def click_button(label: str) -> str:
    return f"""(() => {{ const b = [...document.querySelectorAll('button')]
      .find(e => e.textContent.trim() === {label!r}); if (!b) return false; b.click();
      return true; }})()"""


def coloured_fraction(png: bytes, box: tuple[float, float, float, float]) -> float:
    """Fraction of saturated (non-grey) pixels in ``box``: springs, nodes, features.

    The viewer's background and grid are white/grey, so they do not count.
    """
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)
    x0, y0, x1, y1 = (int(v) for v in box)
    crop = img[max(y0, 0) : y1, max(x0, 0) : x1]
    sat = crop.max(axis=-1) - crop.min(axis=-1)
    return float((sat > 60).mean())


@pytest.fixture(scope="module")
def browser():
    with Chromium(timeout_s=90) as c:
        yield c


def wait_scene(browser: Chromium, tmp_path, name: str) -> float:
    rect = browser.wait_for(CANVAS_RECT, timeout_s=30)
    left = browser.evaluate(PANEL_LEFT) or rect[0] + rect[2]
    box = (rect[0], rect[1] + 150, min(left, rect[0] + rect[2]), rect[1] + rect[3])
    frac = 0.0
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        path = browser.screenshot(tmp_path / f"{name}.png")
        frac = coloured_fraction(path.read_bytes(), box)
        if frac > 0.01:
            break
        browser.pump(0.5)
    return frac


def test_replay_page(browser, trial_dir, tmp_path):
    v = ReplayViewer(trial_dir, host="127.0.0.1", port=0, verbose=False, autoplay=False)
    try:
        browser.requests.clear()
        browser.navigate(v.url)
        browser.wait_for("document.querySelector('#cadet-simplex') !== null", timeout_s=40)
        frac = wait_scene(browser, tmp_path, "replay")
        assert frac > 0.01, f"3D canvas looks empty ({frac:.4f} coloured)"
        dom = browser.evaluate("""(() => ({
          status: !!document.querySelector('#cadet-status'),
          bars: document.querySelectorAll('#cadet-belief .cadet-bar').length,
          simplex: !!document.querySelector('#cadet-simplex'),
          phase: (document.querySelector('#cadet-phase') || {}).textContent,
          backend: !!document.querySelector('#cadet-backend'),
          uplots: document.querySelectorAll('.uplot').length,
          sliders: document.querySelectorAll('[role=slider]').length,
          buttons: [...document.querySelectorAll('button')].map(b => b.textContent.trim()),
        }))()""")
        assert dom["status"] and dom["simplex"] and dom["backend"] and dom["bars"] == 3
        assert dom["phase"] == "probe"
        assert dom["uplots"] >= 2 and dom["sliders"] >= 1
        assert {"Play", "Pause", "◀ Step", "Step ▶"} <= set(dom["buttons"])
        # the transport works from the page
        assert browser.evaluate(click_button("Step ▶"))
        deadline = time.monotonic() + 10
        while v.cursor != 1 and time.monotonic() < deadline:
            browser.pump(0.1)
        assert v.cursor == 1
        browser.pump(0.5)
        assert browser.requests, "no requests recorded"
        assert browser.foreign_requests() == []
    finally:
        v.close()


def test_live_page_and_restart(browser, tmp_path):
    v = LiveViewer(
        host="127.0.0.1",
        port=0,
        scenarios=("synthetic", "other"),
        policies=("cadet", "none"),
        verbose=False,
    )
    got: list[dict] = []
    v.on_restart(got.append)
    try:
        browser.requests.clear()
        browser.navigate(v.url)
        for f in synthetic_frames(60):
            v.publish(f)
            time.sleep(0.005)
        browser.wait_for("document.querySelector('#cadet-simplex') !== null", timeout_s=40)
        frac = wait_scene(browser, tmp_path, "live")
        assert frac > 0.01, f"3D canvas looks empty ({frac:.4f} coloured)"
        assert (
            browser.evaluate("document.querySelector('#cadet-status').textContent").count("live")
            == 1
        )
        assert browser.evaluate(click_button("Restart"))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            browser.pump(0.1)
        assert got == [{"scenario": "synthetic", "mode": "decoupled", "policy": "cadet"}]
        assert browser.foreign_requests() == []
    finally:
        v.close()


def test_autoplay_starts_at_the_first_page_load(browser, trial_dir):
    """Autoplay started at server start: a page opened a few seconds later found the
    replay nearly over."""
    v = ReplayViewer(trial_dir, host="127.0.0.1", port=0, verbose=False)
    try:
        time.sleep(1.0)
        assert not v.playing and v.cursor == 0  # nobody is watching yet
        browser.navigate(v.url)
        deadline = time.monotonic() + 40
        while not v.playing and time.monotonic() < deadline:
            browser.pump(0.2)
        assert v.playing
    finally:
        v.close()
