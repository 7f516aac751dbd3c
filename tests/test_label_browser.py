"""The labeling page in a real browser (headless Chromium from Debian's packages, driven by Selenium): a click
adds a point, a drag corrects it on a later frame, a key marks it occluded and another accepts it, and the
set written holds exactly that. Skipped, saying so, where chromium or chromedriver is absent."""

from __future__ import annotations

import os
import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from bootstap.data.labeled.tapvid import iter_raw
from bootstap.label.clips import FrameSize, read_clips
from bootstap.label.export import write_set
from bootstap.label.propose import Proposer
from bootstap.label.server import address, create_app, listen
from bootstap.label.session import Session, sidecar_path
from model.tracker import TrackResult
from media_files import write_mp4

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--window-size=1200,800"]
SHOTS = os.environ.get("BOOTSTAP_LABEL_SHOTS")  # a folder: the test's screenshot is kept there


def moving_video(path: Path, frames: int = 24, h: int = 48, w: int = 64) -> Path:
    """A smooth random texture panning left 1 px per frame."""
    rng = np.random.default_rng(1)
    big = cv2.GaussianBlur(rng.random((h, w + frames, 3)).astype(np.float32), (0, 0), 1.5)
    big = np.clip((big - big.mean()) * 900 + 128, 0, 255).astype(np.uint8)
    return write_mp4(path, [np.ascontiguousarray(big[:, t:t + w]) for t in range(frames)])


class PanTracker:
    """The video's own motion, known: 1 px left per frame (backward: right); visible. A stand-in for the model,
    so the page's proposals can be checked exactly (the real tracker behind the server: test_label_server)."""

    def track(self, video, queries, online=True):
        q = np.asarray(queries, np.float32)
        t = np.arange(len(video), dtype=np.float32)
        forward = len(video) < 2 or np.abs(video[1, :, :-1].astype(int) - video[0, :, 1:]).mean() < \
            np.abs(video[1, :, 1:].astype(int) - video[0, :, :-1]).mean()
        step = -1.0 if forward else 1.0
        tracks = np.stack([q[:, 1:2] + step * t, np.repeat(q[:, 2:3], len(t), 1)], -1)
        ones = np.ones(tracks.shape[:2], np.float32)
        return TrackResult(tracks, ones > 0, ones, video.shape[1:3])


@pytest.fixture
def browser(tmp_path):
    if not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)):
        pytest.skip(f"no headless browser: needs {CHROMIUM} and {CHROMEDRIVER} (apt-get install chromium chromium-driver)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install selenium)")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in [*FLAGS, f"--user-data-dir={tmp_path / 'profile'}"]:
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    yield driver
    driver.quit()


@pytest.fixture
def page(tmp_path):
    """The page's server in a thread, over two clips of a panning video, `PanTracker` proposing."""
    from werkzeug.serving import make_server

    video = moving_video(tmp_path / "pan.mp4")
    clips, src = read_clips(str(video), None, 8, 2, FrameSize())
    out = tmp_path / "pan.pkl"
    session = Session.open(clips, {"clip_len": 8}, sidecar_path(out), Proposer(PanTracker(), [c.frames for c in clips]),
                           {**src.describe(), "checkpoints": ["pan"], "refine": ["none"]})
    app = create_app(session, lambda: {**write_set(session, out), "message": f"wrote {out}"})
    sock = listen("127.0.0.1", 0)
    server = make_server("127.0.0.1", sock.getsockname()[1], app, threaded=True, fd=sock.fileno())
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield address(sock, "127.0.0.1"), session, out
    server.shutdown()
    thread.join(10)
    sock.close()


def _idle(driver, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if driver.execute_script("return document.body.dataset.busy") == "0":
            return
        time.sleep(0.05)
    raise AssertionError(f"the page stayed busy: {driver.find_element('id', 'status').text}")


def _at(driver, canvas, x: float, y: float):
    """The canvas offset (from its centre, as Selenium wants it) of image point (x, y)."""
    sx, sy = driver.execute_script("return labelApp.toScreen(arguments[0], arguments[1])", float(x), float(y))
    return sx - canvas.size["width"] / 2, sy - canvas.size["height"] / 2


def test_click_drag_occlude_accept_and_the_set_holds_it(browser, page, tmp_path):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    url, session, out = page
    browser.get(url)
    _idle(browser)
    canvas = browser.find_element("id", "view")
    body = browser.find_element("tag name", "body")
    zoom = browser.execute_script("return labelApp.view.zoom")
    assert zoom > 4  # a 64x48 clip fitted to the page

    ActionChains(browser, duration=50).move_to_element_with_offset(canvas, *_at(browser, canvas, 20.5, 24.5)).click().perform()
    _idle(browser)
    (p,) = session.points[0].values()
    ((t, (x, y)),) = p.keyframes.items()
    assert t == 0 and abs(x - 20.5) < 1.5 / zoom + 1e-3 and abs(y - 24.5) < 1.5 / zoom + 1e-3
    assert p.state == "proposed"

    body.send_keys(*[Keys.ARROW_RIGHT] * 5)
    assert browser.execute_script("return labelApp.t") == 5
    start = session.points[0][p.id].track[5]
    dx, dy = 40, -25  # screen pixels
    ActionChains(browser, duration=50).move_to_element_with_offset(canvas, *_at(browser, canvas, *start)).click_and_hold() \
        .move_by_offset(dx // 2, dy // 2).move_by_offset(dx - dx // 2, dy - dy // 2).release().perform()
    _idle(browser)
    p = session.points[0][p.id]
    assert sorted(p.keyframes) == [0, 5] and p.state == "corrected"
    assert np.allclose(p.keyframes[5], start + np.array([dx, dy]) / zoom, atol=1.5 / zoom)
    t = np.arange(6)
    w = t / 5  # re-tracked from both keyframes and blended by time, not interpolated between them
    expect_x = (1 - w) * (x - t) + w * (p.keyframes[5][0] + (5 - t))
    assert np.allclose(p.track[:6, 0], expect_x, atol=1e-4) and np.allclose(p.track[5:, 0], p.keyframes[5][0] - t[:3])
    page_track = browser.execute_script("return labelApp.clip.points[0].track")
    assert np.allclose(page_track, p.track, atol=1e-4)  # the page shows what the server holds

    body.send_keys(Keys.ARROW_RIGHT, Keys.ARROW_RIGHT, "o")
    _idle(browser)
    body.send_keys("a")
    _idle(browser)
    p = session.points[0][p.id]
    assert p.events == {7: False} and p.state == "accepted"
    assert "#0 accepted" in browser.find_element("id", "points").text
    assert browser.find_element("id", "sel-state").text == "accepted"
    if SHOTS:
        browser.save_screenshot(str(Path(SHOTS) / "label_page.png"))
    png = tmp_path / "page.png"
    assert browser.save_screenshot(str(png)) and png.stat().st_size > 10_000

    browser.find_element("id", "export").click()
    _idle(browser)
    assert browser.find_element("id", "status").text == f"wrote {out}"
    ((name, entry),) = iter_raw(out)
    assert name == "pan-000000"
    h, w = session.clips[0].size_hw
    assert np.allclose(entry["points"][0] * [w, h], p.track) and np.allclose(entry["points"][0, 0] * [w, h], [x, y])
    assert entry["occluded"][0].tolist() == [False] * 7 + [True]
