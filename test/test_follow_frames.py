"""follow_frames: sgdepth_node and lane_node process exactly the frames announced on /perception/frames_taken.

Real nodes with the bundled weights; the probe plays the camera (10 Hz) and the leader (detection_node
announces each frame it starts on, see test_detection_node), announcing only every third frame.
"""
from __future__ import annotations

import time

from perception_msgs.msg import DepthSegmentation, LaneArray
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from harness import node, poll_until, wait_until
from perception_nodes.nodes.common import ns_to_stamp, stamp_to_ns
from test_lane_node import synthetic_frame

T0 = 1_700_000_000_000_000_000


def follow_graph() -> dict:
    return {"nodes": [
        node("sgdepth_node", "sgdepth", parameters={"threads": 1, "follow_frames": True}, restart="never"),
        node("lane_node", "lane", parameters={"threads": 1, "follow_frames": True, "roi_timeout_s": 5.0},
             restart="never")]}


def announce(pub, stamp_ns: int) -> None:
    pub.publish(Header(stamp=ns_to_stamp(stamp_ns), frame_id="camera"))


def test_followers_process_only_the_announced_frames(probe, ros_graph) -> None:
    depth = probe.subscribe("/perception/depth_seg", DepthSegmentation, transform=lambda m: stamp_to_ns(m.header.stamp))
    lanes = probe.subscribe("/perception/lanes", LaneArray,
                            transform=lambda m: (stamp_to_ns(m.header.stamp), m.roi_source))
    images = probe.publisher("/camera/image_raw", Image)
    taken = probe.publisher("/perception/frames_taken", Header)
    launcher = ros_graph(follow_graph())
    for name, line in (("sgdepth", "SGDepth from"), ("lane", "PINet from")):
        assert launcher.wait_for_log(name, line, timeout=90), launcher.logs(name)
    probe.wait_for_subscribers(images, n=2, timeout=30)
    probe.wait_for_subscribers(taken, n=2, timeout=30)
    # warm-up: until a frame makes it through both (the readers may match the probe's writers late)
    warm = T0 - 10_000_000_000
    deadline = time.monotonic() + 60
    while not (depth.count and lanes.count):
        assert time.monotonic() < deadline, (launcher.logs("sgdepth"), launcher.logs("lane"))
        warm += 1_000_000
        images.publish(synthetic_frame(warm))
        announce(taken, warm)
        poll_until(lambda: depth.count and lanes.count, 1.0)
    # then one more warm-up frame through both: every earlier warm-up frame is decided once its results
    # are in (the followers take frames in stamp order), so none is counted below
    warm += 1_000_000
    images.publish(synthetic_frame(warm))
    announce(taken, warm)
    wait_until(lambda: warm in depth.items and any(s == warm for s, _ in lanes.items), 60,
               lambda: f"warm-up frame {warm}: {launcher.logs('sgdepth')} {launcher.logs('lane')}")
    n_depth, n_lanes = depth.items.index(warm) + 1, [s for s, _ in lanes.items].index(warm) + 1

    stamps = [T0 + k * 100_000_000 for k in range(12)]
    announced = stamps[::3]
    for k, stamp in enumerate(stamps):
        if k == 6:  # the announcement may arrive before the image: matched by stamp, not order
            announce(taken, stamp)
            images.publish(synthetic_frame(stamp))
        else:
            images.publish(synthetic_frame(stamp))
            if stamp in announced:
                announce(taken, stamp)
        time.sleep(0.1)  # a 10 Hz camera (the pace of the input, not a wait for anything)
    # a last announced frame after all the others: once its results are in, every frame before it has been
    # decided (taken or dropped), so "nothing else" is an event, not a quiet period
    sentinel = stamps[-1] + 100_000_000
    images.publish(synthetic_frame(sentinel))
    announce(taken, sentinel)
    wait_until(lambda: sentinel in depth.items and any(s == sentinel for s, _ in lanes.items), 60,
               lambda: f"sentinel frame: {launcher.logs('sgdepth')} {launcher.logs('lane')}")
    got_depth = depth.items[n_depth:]
    got_lanes = lanes.items[n_lanes:]
    assert sorted(got_depth) == announced + [sentinel]
    assert sorted(s for s, _ in got_lanes) == announced + [sentinel]
    assert all(source == LaneArray.ROI_DYNAMIC for _, source in got_lanes)  # paired with the same frame's seg
    assert set(launcher.status()[n].exit_codes for n in ("sgdepth", "lane")) == {()}
