"""A results MCAP opens in Foxglove (issue 25 item 6): what the recorder writes carries, per channel, a ros2msg
schema with every dependent definition and CDR messages, so a third-party reader decodes every message from
the file alone: here the `mcap` package's reader, and rosbags' typestore built from the schema text embedded
in the file (an empty store per channel, not our perception_msgs definitions)."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

TOPICS = ["/camera/image_raw", "/perception/depth_seg", "/perception/detections", "/perception/lanes",
          "/perception/objects", "/perception/scene"]


def _messages():
    """One message per topic, as the graph publishes them (stamp 7.5 s, frame 'camera')."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Point32, Polygon
    from perception_msgs.msg import (
        DepthSegmentation,
        Detection,
        DetectionArray,
        Lane,
        LaneArray,
        ObjectArray,
        ObjectDistance,
        Scene,
        StageLatency,
    )
    from std_msgs.msg import Header

    from perception_nodes.core.image_codec import numpy_to_image

    header = Header(stamp=Time(sec=7, nanosec=500_000_000), frame_id="camera")
    frame = np.arange(6 * 8 * 3, dtype=np.uint8).reshape(6, 8, 3)
    depth = np.array([[1.5, 2.0, np.nan, 4.0], [5.0, 6.0, 7.0, 80.0], [0.5, 0.25, 9.0, 10.0]], np.float32)
    ids = np.array([[0, 0, 1, 255], [0, 13, 13, 1], [2, 2, 0, 0]], np.uint8)
    triangle = Polygon(points=[Point32(x=0.0, y=6.0), Point32(x=4.0, y=2.0), Point32(x=8.0, y=6.0)])
    car = Detection(x_min=1.0, y_min=2.0, x_max=5.0, y_max=6.0, class_id=0, label="vehicle", category=0, score=0.9)
    light = Detection(x_min=6.0, y_min=0.0, x_max=7.0, y_max=2.0, class_id=2, label="traffic_light", category=2,
                      score=0.8, light_state=1, light_confidence=0.95)
    return {
        "/camera/image_raw": numpy_to_image(frame, "bgr8", header),
        "/perception/depth_seg": DepthSegmentation(
            header=header, depth=numpy_to_image(depth, "32FC1", header), class_ids=numpy_to_image(ids, "mono8", header),
            scale_method=DepthSegmentation.SCALE_GROUND_PLANE, scale_factor=1.5, road_polygon=triangle,
            sidewalk_polygons=[triangle, triangle], processing_ms=42.0),
        "/perception/detections": DetectionArray(header=header, detections=[car, light], model="yolo.pt",
                                                 processing_ms=120.0),
        "/perception/lanes": LaneArray(header=header, lanes=[Lane(points=list(triangle.points), confidence=0.7,
                                                                  position=Lane.POSITION_EGO_LEFT)],
                                       roi_polygon=list(triangle.points), roi_source=LaneArray.ROI_STATIC,
                                       ego_offset=float("nan")),
        "/perception/objects": ObjectArray(header=header, objects=[ObjectDistance(
            detection=car, distance_m=12.5, distance_valid=True, track_id=4, smoothed_distance_m=12.0,
            range_rate_mps=-1.5, ttc_s=float("inf"), in_ego_lane=True)], depth_timeouts_total=3),
        "/perception/scene": Scene(header=header, light_state=1, light_confidence=0.95, signs_ahead=[1, 9],
                                   vehicle_ahead=True, nearest_track_id=4, nearest_distance_m=12.0,
                                   nearest_ttc_s=float("inf"), warnings=9, warning_texts=["FCW", "red light"],
                                   latency=[StageLatency(stage="detection", latency_ms=130.0, processing_ms=120.0)]),
    }


def _flushed_messages(path: Path) -> int:
    """Messages in the chunks written so far to an MCAP file the recorder still has open."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    count = 0
    try:
        with open(path, "rb") as stream:
            for record in StreamReader(stream).records:
                count += isinstance(record, Message)
    except Exception:  # the unfinished end of the file: no footer yet
        pass
    return count


def test_the_recorders_mcap_decodes_from_its_own_schemas_with_mcap_and_rosbags(probe, ros_graph,
                                                                                tmp_path: Path) -> None:
    from harness import node
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from perception_nodes.bag.layout import storage_file_name

    sent = _messages()
    out = tmp_path / "results"
    launcher = ros_graph({"nodes": [node("recorder", parameters={
        "output": str(out), "topics": TOPICS, "compression": "zstd", "flush_interval_s": 0.1}, restart="never")]})
    publishers = {topic: probe.publisher(topic, type(msg)) for topic, msg in sent.items()}
    for topic, pub in publishers.items():
        probe.wait_for_subscribers(pub, timeout=30)  # the recorder subscribes once it sees the publisher
        pub.publish(sent[topic])
    file = storage_file_name(out, 0, "mcap")
    deadline = time.monotonic() + 20
    while _flushed_messages(file) < len(sent):  # every message is in a flushed chunk
        assert time.monotonic() < deadline, f"{file}: {_flushed_messages(file)} of {len(sent)} messages flushed"
        time.sleep(0.1)
    launcher.stop()
    assert launcher.wait_for_log("recorder", "closed", timeout=10), launcher.logs("recorder")

    decoded = {}
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert sorted(c.topic for c in summary.channels.values()) == sorted(TOPICS)
        for schema, channel, message in reader.iter_messages():
            assert (schema.encoding, channel.message_encoding) == ("ros2msg", "cdr"), channel.topic
            assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
            store = get_typestore(Stores.EMPTY)  # nothing but the schema text the file carries
            store.register(get_types_from_msg(schema.data.decode(), schema.name))
            decoded[channel.topic] = store.deserialize_cdr(message.data, schema.name)
    assert sorted(decoded) == sorted(TOPICS)

    image = decoded["/camera/image_raw"]
    assert (image.header.stamp.sec, image.header.stamp.nanosec, image.header.frame_id) == (7, 500_000_000, "camera")
    assert (image.width, image.height, image.encoding) == (8, 6, "bgr8")
    assert np.array_equal(image.data, np.arange(6 * 8 * 3, dtype=np.uint8))

    seg = decoded["/perception/depth_seg"]
    depth = np.frombuffer(seg.depth.data.tobytes(), "<f4").reshape(3, 4)
    assert seg.depth.encoding == "32FC1" and depth[1, 3] == 80.0 and math.isnan(depth[0, 2])
    assert seg.class_ids.data[5] == 13 and (seg.scale_method, seg.scale_factor) == (2, 1.5)
    assert [(p.x, p.y) for p in seg.sidewalk_polygons[1].points] == [(0, 6), (4, 2), (8, 6)]

    detections = decoded["/perception/detections"]
    assert [(d.label, d.category, d.light_state) for d in detections.detections] == \
        [("vehicle", 0, 0), ("traffic_light", 2, 1)]
    assert detections.detections[0].x_max == 5.0 and detections.model == "yolo.pt"

    lanes = decoded["/perception/lanes"]
    assert (lanes.lanes[0].position, len(lanes.lanes[0].points), lanes.roi_source) == (-1, 3, 1)
    assert math.isnan(lanes.ego_offset)

    (obj,) = decoded["/perception/objects"].objects
    assert (obj.detection.label, obj.track_id, obj.distance_m, obj.ttc_s) == ("vehicle", 4, 12.5, math.inf)
    assert decoded["/perception/objects"].depth_timeouts_total == 3

    scene = decoded["/perception/scene"]
    assert list(scene.signs_ahead) == [1, 9] and scene.warning_texts == ["FCW", "red light"]
    assert (scene.latency[0].stage, scene.latency[0].latency_ms) == ("detection", 130.0)
    assert scene.warnings == 9 and scene.nearest_ttc_s == math.inf
