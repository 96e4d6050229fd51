"""HUD rendering (panel, icons, partial marking) and the live HTTP server (without a browser)."""
from __future__ import annotations

import http.client
import itertools
import json
import threading
import urllib.error
import urllib.request

import cv2
import numpy as np
import pytest

from perception_nodes.classes import (CATEGORY_VEHICLE, LIGHT_GREEN, LIGHT_OFF, LIGHT_RED, LIGHT_UNKNOWN,
                                      LIGHT_YELLOW, NUM_SIGN_TYPES, SIDEWALK)
from perception_nodes.fusion.scene import FusedObject, SceneSummary, summarise
from perception_nodes.hud.icons import light_icon, light_status, sign_icon
from perception_nodes.hud.live import LiveServer, scene_state
from perception_nodes.hud.render import (PARTIAL_COLOUR, HudLanes, HudSegmentation, panel_width, render_hud)

H, W = 360, 640


def _frame(value: int = 90) -> np.ndarray:
    return np.full((H, W, 3), value, np.uint8)


def _panel(img: np.ndarray) -> np.ndarray:
    return img[:, W:]


def test_render_adds_a_panel_on_the_right_and_keeps_the_frame() -> None:
    frame = _frame()
    out = render_hud(frame)
    assert out.shape == (H, W + panel_width(H), 3)
    np.testing.assert_array_equal(out[:, :W], frame)  # nothing given, nothing drawn on the frame
    assert (_panel(out) != _panel(out)[0, 0]).any()  # the panel has content (title, icons)
    with pytest.raises(ValueError):
        render_hud(np.zeros((H, W), np.uint8))


def test_render_does_not_modify_a_read_only_input() -> None:
    frame = _frame()
    frame.setflags(write=False)
    render_hud(frame, [FusedObject(box=(10, 10, 50, 50), category=CATEGORY_VEHICLE, distance_m=5.0)])
    assert (frame == 90).all()


def test_panel_shows_the_light_state() -> None:
    panels = {s: _panel(render_hud(_frame(), scene=SceneSummary(light_state=s)))
              for s in (LIGHT_UNKNOWN, LIGHT_RED, LIGHT_YELLOW, LIGHT_GREEN, LIGHT_OFF)}
    for a, b in itertools.combinations(panels, 2):
        assert (panels[a] != panels[b]).any(axis=2).sum() > 100, (a, b)
    assert light_status(LIGHT_GREEN)[0] == "PASS" and light_status(LIGHT_YELLOW)[0] == "WARNING"
    assert light_status(LIGHT_RED)[0] == "STOP" and light_status(LIGHT_OFF)[0] == "OFF"
    assert light_status(LIGHT_UNKNOWN)[0] == "NO LIGHT"


def test_every_sign_type_has_its_own_icon() -> None:
    icons = [sign_icon(t, 64).astype(np.int16) for t in range(NUM_SIGN_TYPES + 1)]
    for a, b in itertools.combinations(range(len(icons)), 2):
        differing = (np.abs(icons[a] - icons[b]).max(axis=2) > 40).mean()
        assert differing > 0.01, f"sign icons {a} and {b} are too similar ({differing:.3f})"
    assert sign_icon(3, 64) is sign_icon(3, 64)  # cached
    assert not sign_icon(3, 64).flags.writeable


def test_light_icons_differ_and_light_the_right_lamp() -> None:
    size = 90
    red, green = light_icon(LIGHT_RED, size), light_icon(LIGHT_GREEN, size)
    top, bottom = red[size // 6 - 4:size // 6 + 4, size // 2], red[5 * size // 6 - 4:5 * size // 6 + 4, size // 2]
    assert top[:, 2].mean() > 200 and bottom.mean() < 80           # red: top lamp lit, bottom dark
    assert green[5 * size // 6, size // 2, 1] > 180
    assert (light_icon(LIGHT_OFF, size) != light_icon(LIGHT_UNKNOWN, size)).any()


def test_panel_shows_the_sign_ahead_and_nearest_distance() -> None:
    none = _panel(render_hud(_frame(), scene=SceneSummary()))
    stop = _panel(render_hud(_frame(), scene=SceneSummary(signs_ahead=[1])))
    near = _panel(render_hud(_frame(), scene=SceneSummary(vehicle_ahead=True, nearest_distance_m=8.0,
                                                         nearest_ttc_s=2.0)))
    assert (none != stop).any(axis=2).sum() > 200
    assert (none != near).any(axis=2).sum() > 200


def test_partial_frames_are_marked() -> None:
    full = render_hud(_frame(), [], SceneSummary())
    partial = render_hud(_frame(), [], SceneSummary(), missing=["depth_seg"])
    orange = np.all(partial == PARTIAL_COLOUR, axis=2)
    assert orange.sum() > 500 and not np.all(full == PARTIAL_COLOUR, axis=2).any()
    assert orange[:, :W].any()  # the frame border too, not only the panel box


def test_boxes_lanes_and_sidewalks_are_drawn() -> None:
    obj = FusedObject(box=(200, 150, 300, 250), category=CATEGORY_VEHICLE, label="vehicle", distance_m=12.0)
    lanes = HudLanes(lines=[(np.array([[100, 359], [300, 200]], np.float32), -1)],
                     ego_polygon=np.array([[100, 359], [300, 200], [340, 200], [540, 359]], np.float32))
    ids = np.zeros((90, 160), np.uint8)
    ids[60:, :20] = SIDEWALK
    out = render_hud(_frame(), [obj], None, lanes, HudSegmentation(class_ids=ids))
    frame = out[:, :W]
    assert (frame[150, 200:300] != 90).any()                       # box edge
    assert tuple(frame[340, 320]) != (90, 90, 90)                  # ego lane fill
    assert frame[350, 10, 0] > 90 and frame[350, 10, 1] < 90       # sidewalk tint (magenta)
    assert tuple(frame[100, 600]) == (90, 90, 90)                  # untouched elsewhere
    polygons = render_hud(_frame(), segmentation=HudSegmentation(
        sidewalk_polygons=[np.array([[0, 300], [50, 300], [50, 359], [0, 359]], np.float32)]))
    assert polygons[340, 10, 0] > 90


def test_warnings_are_drawn_on_the_frame() -> None:
    objs = [FusedObject(box=(280, 200, 360, 260), category=CATEGORY_VEHICLE, distance_m=6.0,
                        smoothed_distance_m=6.0, ttc_s=1.0)]
    scene = summarise(objs, None, (W, H))
    assert scene.warning_texts
    out = render_hud(_frame(), objs, scene)
    assert (out[5:40, :200, 2] > 150).sum() > 200  # red banner at the top left


def test_scene_state_text() -> None:
    state = scene_state(SceneSummary(light_state=LIGHT_RED, signs_ahead=[11], vehicle_ahead=True,
                                     nearest_distance_m=12.5, nearest_ttc_s=float("inf")),
                        stamp_ns=5, missing=["lanes"], latency_ms={"fusion": 12.0})
    assert state["light_status"] == "STOP"
    assert "speed_limit_50" in state["text"] and "12.5 m" in state["text"] and "not closing" in state["text"]
    assert "fusion 12 ms" in state["text"] and state["partial"] == ["lanes"]
    assert scene_state(None)["light_status"] == "NO DATA"


def _get(url: str, timeout: float = 5.0) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as error:
        return error.code, error.read(), error.headers.get("Content-Type", "")


def test_live_server_serves_page_frame_scene_and_stops() -> None:
    server = LiveServer(0)
    port = server.start()
    try:
        assert _get(server.url + "frame.jpg")[0] == 503  # nothing yet
        status, body, ctype = _get(server.url)
        assert status == 200 and b"/scene.json" in body and ctype.startswith("text/html")
        server.update(render_hud(_frame(40)), scene_state(SceneSummary(light_state=LIGHT_GREEN)))
        status, body, ctype = _get(server.url + "frame.jpg")
        decoded = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        assert status == 200 and ctype == "image/jpeg" and decoded.shape == (H, W + panel_width(H), 3)
        state = json.loads(_get(server.url + "scene.json")[1])
        assert state["light_status"] == "PASS" and state["frame"] == 1
        assert _get(server.url + "nope")[0] == 404
    finally:
        server.stop()
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1)


def _read_mjpeg_part(response: http.client.HTTPResponse) -> bytes:
    assert response.readline().strip() == b"--frame"
    headers = {}
    while (line := response.readline().strip()):
        key, value = line.decode().split(":", 1)
        headers[key.lower()] = value.strip()
    body = response.read(int(headers["content-length"]))
    response.readline()
    return body


def test_mjpeg_stream_delivers_new_frames_and_ends_on_stop() -> None:
    server = LiveServer(0)
    server.start()
    try:
        server.update(_frame(10))
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
        conn.request("GET", "/stream.mjpg")
        response = conn.getresponse()
        assert response.getheader("Content-Type").startswith("multipart/x-mixed-replace")
        first = cv2.imdecode(np.frombuffer(_read_mjpeg_part(response), np.uint8), cv2.IMREAD_COLOR)
        server.update(_frame(200))
        second = cv2.imdecode(np.frombuffer(_read_mjpeg_part(response), np.uint8), cv2.IMREAD_COLOR)
        assert abs(int(first.mean()) - 10) < 5 and abs(int(second.mean()) - 200) < 5
    finally:
        server.stop()  # returns although a stream is open ...
    # ... and ends that stream: the client reads it to its end (EOF) instead of running into its own 5 s
    # socket timeout (socket.timeout here), which is what a stream left open by stop() would do
    response.read()
    assert response.isclosed()
    conn.close()


def test_live_server_bounds_streams_but_not_the_other_requests() -> None:
    server = LiveServer(0, max_clients=1, max_streams=1)
    server.start()
    try:
        server.update(_frame(10))
        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=5)
        conn.request("GET", "/stream.mjpg")  # holds the only stream slot
        response = conn.getresponse()
        _read_mjpeg_part(response)
        assert _get(server.url + "stream.mjpg")[0] == 503  # a second stream is refused at once ...
        assert _get(server.url + "healthz")[0] == 200      # ... the page is not
    finally:
        server.stop()
        conn.close()
    assert threading.active_count() < 50


def test_hud_demo_command_writes_a_png(tmp_path) -> None:
    from perception_nodes.cli import main

    out = tmp_path / "hud.png"
    assert main(["hud-demo", "--out", str(out), "--frame", "1"]) == 0
    image = cv2.imread(str(out))
    assert image is not None and image.shape == (720, 1280 + panel_width(720), 3)
