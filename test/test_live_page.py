"""The live HUD page in a real headless browser (Debian's chromium): it loads, frames change, scene text shows.

The HUD server is fed with HUD frames we render; between two screenshots the frame and the scene change.
The screenshots' pixels are checked (the frame area, the light-status box), and the DOM the page built
by polling /scene.json is checked for the scene text.
"""
from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception_nodes.classes import LIGHT_GREEN, LIGHT_RED
from perception_nodes.fusion.scene import SceneSummary
from perception_nodes.hud.live import LiveServer, scene_state
from perception_nodes.hud.render import render_hud

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(not CHROMIUM.exists(),
                                reason="/usr/bin/chromium is absent (apt-get install -y chromium)")
WINDOW = (1000, 800)
# page layout (see hud/live.py PAGE): the frame at the top left, 960 px wide; the light box under it
FRAME_PIXEL = (300, 200)          # x, y inside the camera part of the HUD image, clear of the panel
LIGHT_BOX_PIXEL = (60, 470)


def _browser(url: str, tmp: Path, screenshot: Path | None) -> str:
    args = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={tmp / 'profile'}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
            "--virtual-time-budget=3000"]
    args += [f"--screenshot={screenshot}"] if screenshot else ["--dump-dom"]
    result = subprocess.run(args + [url], capture_output=True, text=True, timeout=90)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


def _shot(url: str, tmp: Path, name: str) -> np.ndarray:
    path = tmp / name
    _browser(url, tmp, path)
    image = cv2.imread(str(path))
    assert image is not None and image.shape[:2] == (WINDOW[1], WINDOW[0]), f"bad screenshot {path}"
    return image


def _feed(server: LiveServer, colour: tuple[int, int, int], light: int) -> None:
    frame = np.full((360, 640, 3), colour, np.uint8)
    scene = SceneSummary(light_state=light, vehicle_ahead=True, nearest_distance_m=12.5,
                         nearest_ttc_s=float("inf"), signs_ahead=[11])
    server.update(render_hud(frame, [], scene), scene_state(scene, stamp_ns=1, latency_ms={"fusion": 9.0}))


def _close(pixel: np.ndarray, bgr: tuple[int, int, int], tol: int = 40) -> bool:
    return bool(np.abs(pixel.astype(int) - np.array(bgr)).max() <= tol)


def test_open_page_follows_new_frames_without_reload(tmp_path: Path) -> None:
    """One page load: the frame changes after the page has fetched two; the screenshot shows the new one."""
    server = LiveServer(0, poll_ms=100)
    server.start()
    stop = threading.Event()

    def switch_when_polled() -> None:
        while not stop.is_set() and server.requests["/frame.jpg"] < 2:
            time.sleep(0.01)
        _feed(server, (30, 200, 230), LIGHT_GREEN)

    feeder = threading.Thread(target=switch_when_polled, daemon=True)
    try:
        _feed(server, (200, 60, 20), LIGHT_RED)
        feeder.start()
        shot = _shot(server.url, tmp_path, "live.png")
    finally:
        stop.set()
        feeder.join(timeout=5)
        server.stop()
    x, y = FRAME_PIXEL
    lx, ly = LIGHT_BOX_PIXEL
    assert server.requests["/frame.jpg"] >= 3 and server.requests["/scene.json"] >= 2, dict(server.requests)
    assert _close(shot[y, x], (30, 200, 230)), f"the open page did not switch frames: {shot[y, x]}"
    assert _close(shot[ly, lx], (90, 220, 60)), f"the open page did not switch scene: {shot[ly, lx]}"


def test_live_page_shows_changing_frames_and_scene_text(tmp_path: Path) -> None:
    server = LiveServer(0, poll_ms=100)
    server.start()
    try:
        _feed(server, (200, 60, 20), LIGHT_RED)            # a blue-ish frame, red light
        first = _shot(server.url, tmp_path, "first.png")
        dom_first = _browser(server.url, tmp_path, None)
        _feed(server, (30, 200, 230), LIGHT_GREEN)         # a yellow-ish frame, green light
        second = _shot(server.url, tmp_path, "second.png")
        dom_second = _browser(server.url, tmp_path, None)
    finally:
        server.stop()
    x, y = FRAME_PIXEL
    assert _close(first[y, x], (200, 60, 20)), f"first frame pixel {first[y, x]}"
    assert _close(second[y, x], (30, 200, 230)), f"second frame pixel {second[y, x]}"
    lx, ly = LIGHT_BOX_PIXEL
    assert _close(first[ly, lx], (50, 50, 255)), f"light box {first[ly, lx]} is not red (STOP)"
    assert _close(second[ly, lx], (90, 220, 60)), f"light box {second[ly, lx]} is not green (PASS)"
    # the scene text block below the bar: light text on the dark page
    text_area = second[520:640, 0:700]
    assert (text_area.max(axis=2) > 180).sum() > 300, "no scene text drawn"
    assert "traffic light: STOP (red)" in dom_first and "traffic light: PASS (green)" in dom_second
    assert "nearest vehicle: 12.5 m, TTC not closing" in dom_second and "speed_limit_50" in dom_second
