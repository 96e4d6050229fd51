"""lane_node as a real process: lanes carry the source stamp, the ROI pairs by stamp or falls back, bad input."""
from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from perception_msgs.msg import DepthSegmentation, LaneArray
from sensor_msgs.msg import Image

from harness import node, poll_until
from perception_nodes.core.image_codec import numpy_to_image
from perception_nodes.nodes.common import ns_to_stamp, stamp_to_ns

W, H = 640, 360
T0 = 1_700_000_000_000_000_000


@pytest.fixture
def tiny_weights(tiny_pinet_weights: Path) -> Path:
    """A small random PINet in our bundle format (the test checks plumbing and ROI, not accuracy)."""
    return tiny_pinet_weights


def lane_graph(**parameters) -> dict:
    base = {"threads": 1, "roi_timeout_s": 3.0, "roi_dilate_px": 4, "roi_erode_px": 2}
    return {"nodes": [node("lane_node", "lane", parameters={**base, **parameters}, restart="never")]}


def road_ids() -> np.ndarray:
    """Quarter-size class map: sky above, a road trapezoid narrowing to (160, 45) from the bottom."""
    ids = np.full((H // 4, W // 4), 10, np.uint8)
    for y in range(45, H // 4):
        half = 20 + (y - 45) * 60 // 45
        ids[y, 80 - half:80 + half] = 0
    return ids


def synthetic_frame(stamp_ns: int) -> Image:
    """A drawn road scene: grey road where road_ids() says, two white ego lines."""
    image = np.full((H, W, 3), (200, 170, 120), np.uint8)
    road = cv2.resize(road_ids(), (W, H), interpolation=cv2.INTER_NEAREST) == 0
    image[road] = (90, 90, 90)
    for x_bottom in (150, 490):
        cv2.line(image, (x_bottom, H - 1), (320 + (x_bottom - 320) // 6, 190), (255, 255, 255), 6)
    msg = numpy_to_image(image, "bgr8")
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = "camera"
    return msg


def depth_seg(stamp_ns: int) -> DepthSegmentation:
    msg = DepthSegmentation()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = "camera"
    ids = road_ids()
    msg.class_ids = numpy_to_image(ids, "mono8", msg.header)
    msg.depth = numpy_to_image(np.ones(ids.shape, np.float32), "32FC1", msg.header)
    return msg


def summary(msg: LaneArray) -> tuple:
    roi = np.array([(p.x, p.y) for p in msg.roi_polygon])
    return (stamp_to_ns(msg.header.stamp), msg.header.frame_id, msg.roi_source, roi, msg.processing_ms,
            len(msg.lanes), msg.ego_lane_area_px, msg.ego_offset)


def start(probe, ros_graph, weights: Path, **parameters):
    results = probe.subscribe("/perception/lanes", LaneArray, transform=summary)
    images = probe.publisher("/camera/image_raw", Image)
    segs = probe.publisher("/perception/depth_seg", DepthSegmentation)
    launcher = ros_graph(lane_graph(weights=str(weights), **parameters))
    assert launcher.wait_for_log("lane", "PINet from", timeout=60), launcher.logs("lane")
    probe.wait_for_subscribers(images, timeout=20)
    if parameters.get("dynamic_roi", True):
        probe.wait_for_subscribers(segs, timeout=20)
        warm_up(results, images, segs)
    return launcher, results, images, segs


def warm_up(results, images, segs, timeout: float = 20.0) -> None:
    """Until one frame pairs with its segmentation: matching on the probe's side does not mean the
    node's reader has matched the probe's writer yet, and a volatile message sent before is lost."""
    deadline = time.monotonic() + timeout
    stamp = 1
    while time.monotonic() < deadline:
        images.publish(synthetic_frame(stamp))
        segs.publish(depth_seg(stamp))
        try:
            if results.wait_for(stamp, timeout=3.0)[-1][2] == LaneArray.ROI_DYNAMIC:
                with results._cond:  # start the test's count from zero
                    results.items.clear()
                    results.arrivals.clear()
                    results.count = 0
                return
        except AssertionError:
            pass
        stamp += 1
    raise AssertionError("lane_node never paired a frame with its segmentation")


def test_lanes_keep_source_stamp_and_use_the_frames_road_roi(probe, ros_graph, tiny_weights: Path) -> None:
    launcher, results, images, segs = start(probe, ros_graph, tiny_weights)
    stamps = [T0 + k * 100_000_000 for k in range(3)]
    for k, stamp in enumerate(stamps):
        if k == 1:  # the segmentation may come first too: pairing is by stamp, not by arrival
            segs.publish(depth_seg(stamp))
            images.publish(synthetic_frame(stamp))
        else:
            images.publish(synthetic_frame(stamp))
            segs.publish(depth_seg(stamp))
        results.wait_for(k + 1, timeout=30)
    got = results.items
    assert [g[0] for g in got] == stamps
    for stamp_ns, frame_id, roi_source, roi, processing_ms, *_ in got:
        assert frame_id == "camera" and roi_source == LaneArray.ROI_DYNAMIC and processing_ms > 0
        # the ROI is the road's hull (scaled x4 to the image), not the static trapezoid
        assert roi[:, 1].min() == pytest.approx(45 * 4, abs=12)
        assert roi[:, 0].min() == pytest.approx(0, abs=12) and roi[:, 0].max() == pytest.approx(W - 1, abs=12)
    assert launcher.status()["lane"].exit_codes == ()


def test_static_roi_when_no_segmentation_arrives(probe, ros_graph, tiny_weights: Path) -> None:
    launcher, results, images, _ = start(probe, ros_graph, tiny_weights, roi_timeout_s=0.3,
                                         static_roi_top_y=0.6)
    images.publish(synthetic_frame(T0))
    stamp_ns, _, roi_source, roi, *_ = results.wait_for(1, timeout=30)[0]
    assert stamp_ns == T0 and roi_source == LaneArray.ROI_STATIC
    assert roi.shape == (4, 2) and roi[:, 1].min() == pytest.approx(0.6 * (H - 1), abs=1)


def test_post_processing_parameters_apply_at_run_time(probe, ros_graph, tiny_weights: Path) -> None:
    launcher, results, images, _ = start(probe, ros_graph, tiny_weights, roi_timeout_s=0.3,
                                         static_roi_top_y=0.6)
    images.publish(synthetic_frame(T0))
    assert results.wait_for(1, timeout=30)[0][3][:, 1].min() == pytest.approx(0.6 * (H - 1), abs=1)
    assert probe.set_parameters("lane", {"static_roi_top_y": 0.7})[0].successful
    images.publish(synthetic_frame(T0 + 100_000_000))
    assert results.wait_for(2, timeout=30)[1][3][:, 1].min() == pytest.approx(0.7 * (H - 1), abs=1)
    assert not probe.set_parameters("lane", {"n_blocks": 2})[0].successful   # shapes the network: read-only


def test_bad_messages_are_dropped_and_the_node_lives_on(probe, ros_graph, tiny_weights: Path) -> None:
    launcher, results, images, segs = start(probe, ros_graph, tiny_weights, roi_timeout_s=0.3)
    bad = synthetic_frame(T0 + 1)
    bad.encoding = "yuv422_fancy"
    images.publish(bad)
    assert launcher.wait_for_log("lane", "dropped message on /camera/image_raw", timeout=20), launcher.logs("lane")
    bad_seg = depth_seg(T0 + 2)
    bad_seg.class_ids.data = bytes(3)  # far too short for its size
    segs.publish(bad_seg)
    assert launcher.wait_for_log("lane", "dropped message on /perception/depth_seg", timeout=20), \
        launcher.logs("lane")
    tiny = numpy_to_image(np.zeros((1, 1, 3), np.uint8), "bgr8")
    tiny.header.stamp = ns_to_stamp(T0 + 3)
    images.publish(tiny)  # decodes, but is too small to detect lanes in
    assert launcher.wait_for_log("lane", "too small", timeout=20), launcher.logs("lane")
    images.publish(synthetic_frame(T0 + 4))
    segs.publish(depth_seg(T0 + 4))
    got = results.wait_for(1, timeout=30)
    assert got[-1][0] == T0 + 4 and got[-1][2] == LaneArray.ROI_DYNAMIC
    assert launcher.status()["lane"].exit_codes == ()


def test_missing_weights_exit_nonzero_naming_file(ros_graph, tmp_path: Path) -> None:
    missing = tmp_path / "no_such_pinet.pt"
    launcher = ros_graph(lane_graph(weights=str(missing)))
    assert launcher.wait(timeout=60) == 1
    assert any(str(missing) in line for line in launcher.logs("lane")), launcher.logs("lane")


def test_mismatched_weights_exit_nonzero(ros_graph, tmp_path: Path) -> None:
    import torch

    wrong = tmp_path / "not_pinet.pkl"
    torch.save({"resizing.conv3.cbr_unit.weight": torch.zeros(16, 8, 3, 3), "layer1.bogus": torch.zeros(1)}, wrong)
    launcher = ros_graph(lane_graph(weights=str(wrong)))
    assert launcher.wait(timeout=60) == 1
    logs = launcher.logs("lane")
    assert any(str(wrong) in line and "missing" in line for line in logs), logs


def test_bundled_weights_find_the_ego_lane(probe, ros_graph) -> None:
    from perception_nodes.lanes.pipeline import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"{DEFAULT_WEIGHTS} not trained yet")
    from perception_nodes.synth import CameraModel, render_scene

    frame = next(f for f in (render_scene(2_000_000 + i, camera=CameraModel().scaled(W, H)) for i in range(20))
                 if len(f.ego_lane_polygon) and not f.meta.get("unmarked"))
    launcher, results, images, segs = start(probe, ros_graph, DEFAULT_WEIGHTS)
    msg = numpy_to_image(frame.image, "bgr8")
    msg.header.stamp = ns_to_stamp(T0)
    seg = DepthSegmentation()
    seg.header = msg.header
    seg.class_ids = numpy_to_image(frame.class_ids, "mono8", msg.header)
    images.publish(msg)
    segs.publish(seg)
    stamp_ns, _, roi_source, _, _, n_lanes, area, offset = results.wait_for(1, timeout=60)[0]
    assert stamp_ns == T0 and roi_source == LaneArray.ROI_DYNAMIC
    assert n_lanes >= 2 and area > 0 and math.isfinite(offset) and abs(offset) < 1


def test_debug_image_only_while_subscribed(probe, ros_graph, tiny_weights: Path) -> None:
    launcher, results, images, segs = start(probe, ros_graph, tiny_weights)
    before = 3
    for k in range(before):            # nobody reads the debug topic: no overlay may be drawn or sent
        images.publish(synthetic_frame(T0 + k))
        segs.publish(depth_seg(T0 + k))
        results.wait_for(k + 1, timeout=30)
    debug = probe.subscribe("/perception/lanes/debug", Image, info=True,
                            transform=lambda m: (stamp_to_ns(m.header.stamp), m.width, m.height, m.encoding))
    k = before
    while debug.count == 0:            # until the node has matched the new reader (slow on a loaded machine)
        assert k < before + 60, f"no debug image for frames {before}..{k - 1}: {launcher.logs('lane')}"
        images.publish(synthetic_frame(T0 + k))
        segs.publish(depth_seg(T0 + k))
        results.wait_for(k + 1, timeout=30)
        poll_until(lambda: debug.count > 0, 1.0)
        k += 1
    stamp_ns, width, height, encoding = debug.items[0]
    assert (width, height, encoding) == (W, H, "bgr8")
    seq = debug.infos[0]["publication_sequence_number"]
    assert 0 < seq < 2**63, f"this RMW gives no publication sequence numbers: {debug.infos[0]}"
    # the writer counts every overlay the node sent, read or not: none for the frames before this reader
    # (the warm-up's and the first `before`), except perhaps the last of them (see test_detection_node)
    index = stamp_ns - T0
    assert before - 1 <= index < k and seq <= index - (before - 1) + 1, (stamp_ns, seq)
    assert launcher.status()["lane"].exit_codes == ()