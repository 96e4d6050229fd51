"""distance_node and gui_node as real processes, fed by the probe (no networks needed)."""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Point32
from perception_msgs.msg import (Detection, DepthSegmentation, DetectionArray, LaneArray, ObjectArray,
                                 ObjectDistance, Scene)
from sensor_msgs.msg import Image

from harness import node, wait_until
from perception_nodes import classes
from perception_nodes.core.image_codec import image_to_numpy, numpy_to_image
from perception_nodes.nodes.common import ns_to_stamp, stamp_to_ns

W, H = 640, 360
BASE_NS = 1_700_000_000_000_000_000


def stamp(k: int) -> int:
    return BASE_NS + k * 100_000_000


def header_of(k: int):
    from std_msgs.msg import Header

    return Header(stamp=ns_to_stamp(stamp(k)), frame_id="camera")


def detections(k: int) -> DetectionArray:
    """A vehicle ahead (its face at 20 - k m in the depth below), a red light and a stop sign."""
    car = Detection(x_min=280.0, y_min=180.0, x_max=360.0, y_max=260.0, label="vehicle",
                    category=Detection.CATEGORY_VEHICLE, score=0.9)
    light = Detection(x_min=300.0, y_min=20.0, x_max=320.0, y_max=60.0, label="traffic_light",
                      category=Detection.CATEGORY_TRAFFIC_LIGHT, score=0.8, light_state=Detection.LIGHT_RED,
                      light_confidence=0.9)
    sign = Detection(x_min=500.0, y_min=100.0, x_max=540.0, y_max=140.0, label="stop",
                     category=Detection.CATEGORY_TRAFFIC_SIGN, score=0.8, sign_type=Detection.SIGN_STOP)
    return DetectionArray(header=header_of(k), detections=[car, light, sign], model="test", processing_ms=5.0)


def depth_seg(k: int) -> DepthSegmentation:
    """Depth at a quarter of the image size: 50 m background, the car face at 20 - k m."""
    depth = np.full((H // 4, W // 4), 50.0, np.float32)
    ids = np.full(depth.shape, classes.ROAD, np.uint8)
    depth[45:65, 70:90] = 20.0 - k
    ids[45:65, 70:90] = classes.CAR
    ids[60:, :10] = classes.SIDEWALK
    return DepthSegmentation(header=header_of(k), depth=numpy_to_image(depth, "32FC1"),
                             class_ids=numpy_to_image(ids, "mono8"), scale_factor=1.0, processing_ms=7.0)


def lanes(k: int) -> LaneArray:
    poly = [Point32(x=x, y=y) for x, y in ((150.0, 359.0), (300.0, 170.0), (340.0, 170.0), (500.0, 359.0))]
    return LaneArray(header=header_of(k), ego_lane_polygon=poly, ego_lane_area_px=1.0, ego_offset=0.1,
                     processing_ms=3.0)


def distance_graph(**parameters) -> dict:
    base = {"image_width": W, "image_height": H, "sync_timeout_s": 0.3}
    return {"nodes": [node("distance_node", "distance", parameters={**base, **parameters}, restart="never")]}


def test_objects_with_distances_and_scene_keep_the_source_stamps(probe, ros_graph) -> None:
    objects = probe.subscribe("/perception/objects", ObjectArray)
    scenes = probe.subscribe("/perception/scene", Scene)
    pubs = {name: probe.publisher(topic, kind) for name, topic, kind in (
        ("det", "/perception/detections", DetectionArray), ("depth", "/perception/depth_seg", DepthSegmentation),
        ("lanes", "/perception/lanes", LaneArray))}
    launcher = ros_graph(distance_graph())
    assert launcher.wait_for_log("distance", "fusing with", timeout=30), launcher.logs("distance")
    for pub in pubs.values():
        probe.wait_for_subscribers(pub, timeout=20)
    n = 5
    for k in range(n):  # depth first for some frames, detections first for others: order must not matter
        order = [("depth", depth_seg(k)), ("lanes", lanes(k)), ("det", detections(k))]
        for name, msg in (order if k % 2 else order[::-1]):
            pubs[name].publish(msg)
        objects.wait_for(k + 1, timeout=15)
    got, got_scenes = objects.wait_for(n, timeout=15), scenes.wait_for(n, timeout=15)
    assert [stamp_to_ns(m.header.stamp) for m in got] == [stamp(k) for k in range(n)]
    assert [stamp_to_ns(m.header.stamp) for m in got_scenes] == [stamp(k) for k in range(n)]
    for k, msg in enumerate(got):
        assert msg.header.frame_id == "camera" and not msg.depth_missing and msg.depth_timeouts_total == 0
        car, light, sign = msg.objects
        assert car.distance_valid and car.distance_status == ObjectDistance.DISTANCE_VALID
        assert abs(car.distance_m - (20.0 - k)) < 1e-3 and car.in_ego_lane
        assert car.track_id == got[0].objects[0].track_id
        assert light.distance_status == ObjectDistance.DISTANCE_NOT_MEASURED and math.isnan(light.distance_m)
        assert sign.detection.sign_type == Detection.SIGN_STOP
    last = got[-1].objects[0]
    assert last.range_rate_mps < -1.0 and 0 < last.ttc_s < 10  # closing at 10 m/s
    scene = got_scenes[-1]
    assert scene.light_state == Detection.LIGHT_RED and scene.warnings & Scene.WARN_RED_LIGHT
    assert list(scene.signs_ahead) == [Detection.SIGN_STOP] and scene.vehicle_ahead
    assert scene.nearest_track_id == last.track_id and abs(scene.nearest_distance_m - last.smoothed_distance_m) < 1e-3
    assert not scene.warnings & Scene.WARN_PARTIAL
    stages = {s.stage: s for s in scene.latency}
    assert set(stages) == {"detection", "depth_seg", "lanes", "fusion"}
    assert stages["detection"].processing_ms == 5.0 and stages["depth_seg"].processing_ms == 7.0
    assert all(s.latency_ms > 0 for s in stages.values())


def test_live_partners_ahead_of_the_detections_pair_and_a_skipped_one_is_not_waited_for(probe, ros_graph) -> None:
    """Live, depth and lanes come long before the same frame's detections (here 0.6 s, over sync_timeout_s):
    each frame is still fused whole. A frame sgdepth skipped (its next frame's depth came) goes out partial
    at once, not after the safety net (5 s here)."""
    import time

    objects = probe.subscribe("/perception/objects", ObjectArray)
    pubs = {name: probe.publisher(topic, kind) for name, topic, kind in (
        ("det", "/perception/detections", DetectionArray), ("depth", "/perception/depth_seg", DepthSegmentation),
        ("lanes", "/perception/lanes", LaneArray))}
    launcher = ros_graph(distance_graph(sync_timeout_s=0.3))
    assert launcher.wait_for_log("distance", "fusing with", timeout=30), launcher.logs("distance")
    for pub in pubs.values():
        probe.wait_for_subscribers(pub, timeout=20)
    for k in range(3):
        pubs["depth"].publish(depth_seg(k))
        pubs["lanes"].publish(lanes(k))
        time.sleep(0.6)  # the scenario itself: detections 0.6 s after their partners (a slower stage)
        pubs["det"].publish(detections(k))
        objects.wait_for(k + 1, timeout=15)
    got = objects.wait_for(3, timeout=15)
    assert [m.depth_missing for m in got] == [False] * 3 and got[-1].depth_timeouts_total == 0
    launcher.stop()

    objects = probe.subscribe("/perception/objects", ObjectArray)
    launcher = ros_graph(distance_graph(sync_timeout_s=10.0))
    assert launcher.wait_for_log("distance", "fusing with", timeout=30), launcher.logs("distance")
    for pub in pubs.values():
        probe.wait_for_subscribers(pub, timeout=20)
    sent = time.monotonic()
    pubs["lanes"].publish(lanes(10))
    pubs["det"].publish(detections(10))
    # sgdepth went on to the next frame: frame 10 has no depth coming. In whichever order the three arrive,
    # the newer depth settles frame 10 (depth is in stamp order); the log line below says which way it went
    pubs["depth"].publish(depth_seg(11))
    (partial,) = objects.wait_for(1, timeout=30)
    # the safety net would take 10 s; the bound leaves a loaded machine 8 s for three messages and one fusion
    assert time.monotonic() - sent < 8.0, "waited for the safety net instead of settling the skipped depth"
    assert stamp_to_ns(partial.header.stamp) == stamp(10) and partial.depth_missing
    launcher.stop()
    assert any("1 partial as a stage skipped them, 0 timed out" in line for line in launcher.logs("distance"))


def test_missing_depth_degrades_to_flagged_detections(probe, ros_graph) -> None:
    objects = probe.subscribe("/perception/objects", ObjectArray)
    scenes = probe.subscribe("/perception/scene", Scene)
    det_pub = probe.publisher("/perception/detections", DetectionArray)
    launcher = ros_graph(distance_graph(use_lanes=False, sync_timeout_s=0.2))
    assert launcher.wait_for_log("distance", "fusing with", timeout=30), launcher.logs("distance")
    probe.wait_for_subscribers(det_pub, timeout=20)
    for k in range(3):
        det_pub.publish(detections(k))
    got = objects.wait_for(3, timeout=15)
    assert [stamp_to_ns(m.header.stamp) for m in got] == [stamp(k) for k in range(3)]
    assert [m.depth_timeouts_total for m in got] == [1, 2, 3]
    for msg in got:
        assert msg.depth_missing and len(msg.objects) == 3
        car = msg.objects[0]
        assert not car.distance_valid and car.distance_status == ObjectDistance.DISTANCE_NO_DEPTH
        assert math.isnan(car.distance_m)
    scene = scenes.wait_for(3, timeout=15)[-1]
    assert scene.warnings & Scene.WARN_PARTIAL and scene.light_state == Detection.LIGHT_RED
    assert any("depth_seg" in t for t in scene.warning_texts)


def camera_image(k: int) -> Image:
    image = np.full((H, W, 3), 60 + 10 * k, np.uint8)
    return numpy_to_image(image, "bgr8", header_of(k))


def hud_summary(msg: Image) -> tuple:
    hud = image_to_numpy(msg)
    return stamp_to_ns(msg.header.stamp), msg.header.frame_id, hud.shape, tuple(int(v) for v in hud[0, 0]), \
        tuple(int(v) for v in hud[220, 320])


def test_gui_node_renders_the_fused_frames_and_marks_partial_ones(probe, ros_graph, tmp_path) -> None:
    from perception_nodes.hud.render import PARTIAL_COLOUR, panel_width

    huds = probe.subscribe("/perception/hud/image", Image, transform=hud_summary)
    pubs = {name: probe.publisher(topic, kind) for name, topic, kind in (
        ("image", "/camera/image_raw", Image), ("det", "/perception/detections", DetectionArray),
        ("depth", "/perception/depth_seg", DepthSegmentation), ("lanes", "/perception/lanes", LaneArray))}
    video = tmp_path / "hud.mp4"
    launcher = ros_graph({"nodes": [
        node("distance_node", "distance", parameters={"image_width": W, "image_height": H}, restart="never"),
        node("gui_node", "gui", parameters={"sync_timeout_s": 3.0, "video_path": str(video)}, restart="never")]})
    assert launcher.wait_for_log("gui", "rendering HUD", timeout=30), launcher.logs("gui")
    assert launcher.wait_for_log("distance", "fusing with", timeout=30), launcher.logs("distance")
    for name, pub in pubs.items():
        probe.wait_for_subscribers(pub, n=2 if name in ("depth", "lanes") else 1, timeout=20)
    for k in range(3):
        for name, msg in (("image", camera_image(k)), ("det", detections(k)), ("depth", depth_seg(k)),
                          ("lanes", lanes(k))):
            pubs[name].publish(msg)
        huds.wait_for(k + 1, timeout=15)
    pubs["image"].publish(camera_image(3))  # no results for this frame: drawn partial after the timeout
    got = huds.wait_for(4, timeout=15)
    assert [g[0] for g in got] == [stamp(k) for k in range(4)]
    for stamp_ns, frame_id, shape, corner, car_pixel in got:
        assert frame_id == "camera" and shape == (H, W + panel_width(H), 3)
    assert all(g[3] != PARTIAL_COLOUR for g in got[:3]) and got[3][3] == PARTIAL_COLOUR
    assert got[0][4] != (60, 60, 60)  # the ego lane / box is drawn over the car area
    launcher.stop()
    assert launcher.wait_for_log("gui", "HUD frames: 4 rendered (1 partial)", timeout=10), launcher.logs("gui")
    import cv2

    capture = cv2.VideoCapture(str(video))
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, first = capture.read()
    capture.release()
    assert frames == 4 and ok and first.shape == (H, W + panel_width(H), 3)


def test_gui_node_draws_the_frames_detection_took_once_their_late_results_are_in(probe, ros_graph) -> None:
    """Live: results come ~1.5 s after their image (over sync_timeout_s 0.5). The first taken frame, before any
    lag is known, is drawn partial by the safety net; after that the wait follows the measured lag and the
    frame is drawn whole. Frames detection_node did not take (older than an announcement, not announced)
    are not drawn and not waited for."""
    import time

    from std_msgs.msg import Header

    from perception_nodes.hud.render import PARTIAL_COLOUR

    huds = probe.subscribe("/perception/hud/image", Image, transform=hud_summary)
    image_pub = probe.publisher("/camera/image_raw", Image)
    objects_pub = probe.publisher("/perception/objects", ObjectArray)
    taken_pub = probe.publisher("/perception/frames_taken", Header)
    params = {"use_objects": True, "use_lanes": False, "use_depth_seg": False, "use_scene": False,
              "sync_timeout_s": 0.5, "ego_mask": ""}
    launcher = ros_graph({"nodes": [node("gui_node", "gui", parameters=params, restart="never")]})
    assert launcher.wait_for_log("gui", "rendering HUD", timeout=30), launcher.logs("gui")
    for pub in (image_pub, objects_pub, taken_pub):
        probe.wait_for_subscribers(pub, timeout=20)
    for k in range(5):
        if k in (0, 3):
            taken_pub.publish(header_of(k))
        image_pub.publish(camera_image(k))
        if k in (0, 3):
            time.sleep(1.5)  # the scenario: results 1.5 s late; the node's wait grows to 1.5 x that lag
            objects_pub.publish(ObjectArray(header=header_of(k)))
        time.sleep(0.2)  # a 5 Hz camera (the pace of the input)
    taken_pub.publish(header_of(5))  # frame 4 was not taken
    got = huds.wait_for(2, timeout=15)
    assert [g[0] for g in got] == [stamp(0), stamp(3)]
    assert got[0][3] == PARTIAL_COLOUR and got[1][3] != PARTIAL_COLOUR
    launcher.stop()
    assert launcher.wait_for_log("gui", "HUD frames: 2 rendered (1 partial)", timeout=10), launcher.logs("gui")
    untaken = [line for line in launcher.logs("gui") if "not taken by detection_node, not drawn" in line]
    assert untaken and " 0 not taken" not in untaken[0]  # 1, 2 and 4, less any the latest-only queue dropped


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_gui_node_serves_the_live_page_without_any_subscriber(probe, ros_graph) -> None:
    import json
    import urllib.request

    port = _free_port()
    pub = probe.publisher("/camera/image_raw", Image)
    params = {"use_objects": False, "use_lanes": False, "use_depth_seg": False, "use_scene": False,
              "live_port": port}
    launcher = ros_graph({"nodes": [node("gui_node", "gui", parameters=params, restart="never")]})
    assert launcher.wait_for_log("gui", f"127.0.0.1:{port}", timeout=30), launcher.logs("gui")
    probe.wait_for_subscribers(pub, timeout=20)
    url = f"http://127.0.0.1:{port}"
    def served_frames() -> int:
        return json.loads(urllib.request.urlopen(url + "/scene.json", timeout=5).read())["frame"]

    for k in range(3):  # one at a time: the camera input is latest-only
        pub.publish(camera_image(k))
        wait_until(lambda: served_frames() >= k + 1, 30, lambda: f"frame {k} on the live page (no subscriber)")
        assert served_frames() == k + 1
    with urllib.request.urlopen(url + "/frame.jpg", timeout=5) as response:
        assert response.headers["Content-Type"] == "image/jpeg" and len(response.read()) > 1000
    assert b"scene.json" in urllib.request.urlopen(url + "/", timeout=5).read()
    launcher.stop()
    assert launcher.wait_for_log("gui", "HUD frames: 3 rendered (0 partial)", timeout=10), launcher.logs("gui")
