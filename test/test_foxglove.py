"""Foxglove live: the conversions of hud/foxglove.py with hand-worked values, and foxglove_node serving them
to a real WebSocket client (test/foxglove_client.py: the Foxglove protocol by hand, decoding with the schema
each channel advertises)."""
from __future__ import annotations

import json
import math
import time

import cv2
import numpy as np
import pytest

from perception_nodes.classes import CATEGORY_PEDESTRIAN, CATEGORY_TRAFFIC_LIGHT, CATEGORY_VEHICLE, LIGHT_RED
from perception_nodes.fusion.scene import FusedObject, SceneSummary
from perception_nodes.hud import foxglove as fx

CAR_COLOUR = {"r": 0.0, "g": 200 / 255, "b": 1.0, "a": 1.0}  # render.CATEGORY_COLOURS[vehicle], BGR (255, 200, 0)


def test_a_stamp_and_a_bgr_colour_in_foxglove_terms() -> None:
    assert fx.timestamp(1_500_000_007) == {"sec": 1, "nsec": 500_000_007}
    assert fx.timestamp(0) == {"sec": 0, "nsec": 0}
    assert fx.rgba((255, 200, 0)) == CAR_COLOUR
    assert fx.rgba((0, 0, 255), 0.5) == {"r": 1.0, "g": 0.0, "b": 0.0, "a": 0.5}


def test_a_detection_becomes_its_box_as_a_line_loop_and_its_label_above_it() -> None:
    car = FusedObject(box=(10.0, 40.0, 110.0, 90.0), category=CATEGORY_VEHICLE, label="vehicle", score=0.87)
    light = FusedObject(box=(200.0, 5.0, 210.0, 30.0), category=CATEGORY_TRAFFIC_LIGHT, label="traffic_light",
                        score=0.9, light_state=LIGHT_RED)
    out = fx.boxes_annotations(2_000_000_500, [car, light])
    stamp = {"sec": 2, "nsec": 500}
    assert out["timestamp"] == stamp and out["circles"] == []
    assert out["points"][0] == {"timestamp": stamp, "type": fx.LINE_LOOP, "thickness": 2.0, "outline_color": CAR_COLOUR,
                                "points": [{"x": 10.0, "y": 40.0}, {"x": 110.0, "y": 40.0}, {"x": 110.0, "y": 90.0},
                                           {"x": 10.0, "y": 90.0}]}
    assert out["texts"][0] == {"timestamp": stamp, "position": {"x": 10.0, "y": 38.0}, "text": "vehicle 0.87",
                               "font_size": 14.0, "text_color": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
                               "background_color": {**CAR_COLOUR, "a": 0.7}}
    # a red light in its lamp's colour (BGR 50, 50, 255); its box touches the top: the label goes inside (5 + 14)
    assert out["points"][1]["outline_color"] == {"r": 1.0, "g": 50 / 255, "b": 50 / 255, "a": 1.0}
    assert out["texts"][1]["text"] == "traffic_light red 0.90"
    assert out["texts"][1]["position"] == {"x": 200.0, "y": 19.0}


def test_a_tracked_object_is_labelled_with_track_distance_and_ttc() -> None:
    lead = FusedObject(box=(0.0, 100.0, 50.0, 150.0), category=CATEGORY_VEHICLE, label="vehicle", track_id=3,
                       distance_m=12.34, smoothed_distance_m=12.0, ttc_s=2.14, in_ego_lane=True)
    walker = FusedObject(box=(60.0, 100.0, 70.0, 150.0), category=CATEGORY_PEDESTRIAN, label="pedestrian")
    out = fx.boxes_annotations(0, [lead, walker], tracked=True)
    assert [t["text"] for t in out["texts"]] == ["#3 vehicle 12.0 m TTC 2.1 s", "pedestrian"]  # NaN: not shown
    assert out["points"][0]["outline_color"] == {"r": 1.0, "g": 80 / 255, "b": 0.0, "a": 1.0}  # in the ego lane
    assert out["points"][1]["outline_color"] == {"r": 220 / 255, "g": 60 / 255, "b": 220 / 255, "a": 1.0}
    closing_never = FusedObject(box=(0.0, 0.0, 1.0, 1.0), category=CATEGORY_VEHICLE, label="vehicle",
                                distance_m=30.0, ttc_s=math.inf)
    assert fx.box_label(closing_never, tracked=True) == "vehicle 30.0 m"


def test_lanes_become_the_roi_the_filled_ego_lane_and_a_strip_per_line() -> None:
    lines = [(np.array([[100.0, 700.0], [300.0, 400.0]]), -1), (np.array([[900.0, 700.0], [700.0, 400.0]]), 2),
             (np.array([[5.0, 5.0]]), 1)]  # one point: no line
    roi = np.array([[0.0, 720.0], [500.0, 380.0], [780.0, 380.0], [1280.0, 720.0]])
    ego = np.array([[100.0, 700.0], [300.0, 400.0], [600.0, 400.0], [800.0, 700.0]])
    out = fx.lane_annotations(7, lines, roi, ego)
    kinds = [(p["type"], p["thickness"], len(p["points"])) for p in out["points"]]
    assert kinds == [(fx.LINE_LOOP, 1.0, 4), (fx.LINE_LOOP, 1.0, 4), (fx.LINE_STRIP, 3.0, 2), (fx.LINE_STRIP, 3.0, 2)]
    assert out["points"][0]["outline_color"] == {"r": 160 / 255, "g": 160 / 255, "b": 160 / 255, "a": 1.0}
    assert out["points"][1]["fill_color"] == {"r": 80 / 255, "g": 200 / 255, "b": 80 / 255, "a": 0.3}
    assert "fill_color" not in out["points"][0]
    assert out["points"][2]["outline_color"] == {"r": 1.0, "g": 230 / 255, "b": 0.0, "a": 1.0}  # the ego lane's line
    assert out["points"][3]["outline_color"] == {"r": 230 / 255, "g": 230 / 255, "b": 230 / 255, "a": 1.0}
    assert out["points"][2]["points"] == [{"x": 100.0, "y": 700.0}, {"x": 300.0, "y": 400.0}]
    empty = fx.lane_annotations(7, [], np.empty((0, 2)), np.empty((0, 2)))
    assert empty["points"] == [] and empty["texts"] == []


def test_the_scene_as_json_says_the_light_the_signs_and_what_is_unknown() -> None:
    scene = SceneSummary(light_state=LIGHT_RED, signs_ahead=[1], vehicle_ahead=True, nearest_distance_m=float("nan"),
                         nearest_ttc_s=math.inf, warnings=8, warning_texts=["red light"])
    out = fx.scene_json(scene, 3_000_000_001, {"detection": 120.0})
    assert out["timestamp"] == {"sec": 3, "nsec": 1} and out["stamp_ns"] == 3_000_000_001
    assert (out["light_status"], out["signs_ahead"], out["warnings"]) == ("STOP", ["stop"], 8)
    assert out["nearest_distance_m"] is None and out["nearest_ttc_s"] == "inf"
    assert "latency: detection 120 ms" in out["text"]
    json.dumps(out, allow_nan=False)  # valid JSON: no NaN / Infinity
    assert set(out) <= set(fx.SCENE_SCHEMA["properties"])
    assert fx.scene_json(None, 0)["light_status"] == "NO DATA"


def _decode(cls, payload: bytes):
    """foxglove-sdk's encoding of a message, decoded from its own protobuf schema (FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = cls.get_schema()
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(payload)


def test_the_annotation_dicts_become_foxglove_messages_field_for_field() -> None:
    from foxglove.messages import ImageAnnotations

    car = FusedObject(box=(10.0, 40.0, 110.0, 90.0), category=CATEGORY_VEHICLE, label="vehicle", score=0.87)
    boxes = fx.boxes_annotations(2_000_000_500, [car])
    msg = _decode(ImageAnnotations, fx.annotations_message(boxes).encode())
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (2, 500)
    (loop,) = msg.points
    assert loop.type == fx.LINE_LOOP and loop.thickness == 2.0
    assert [(p.x, p.y) for p in loop.points] == [(10, 40), (110, 40), (110, 90), (10, 90)]
    assert (loop.outline_color.r, loop.outline_color.g, loop.outline_color.b) == (0.0, 200 / 255, 1.0)
    (label,) = msg.texts
    assert (label.text, label.position.x, label.position.y, label.font_size) == ("vehicle 0.87", 10, 38, 14)
    assert label.background_color.a == 0.7
    ego = np.array([[0.0, 10.0], [5.0, 0.0], [10.0, 10.0]])
    lanes = _decode(ImageAnnotations, fx.annotations_message(fx.lane_annotations(1, [], ego, ego)).encode())
    assert [p.type for p in lanes.points] == [fx.LINE_LOOP, fx.LINE_LOOP]
    assert lanes.points[1].fill_color.a == 0.3 and not lanes.points[0].HasField("fill_color")


def test_images_become_a_jpeg_and_a_32fc1_raw_image() -> None:
    from foxglove.messages import CompressedImage, RawImage

    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, 32:] = (0, 0, 255)  # right half red
    jpeg = _decode(CompressedImage, fx.jpeg_image(5_000_000_000, "camera", frame, 90).encode())
    assert (jpeg.format, jpeg.frame_id, jpeg.timestamp.seconds) == ("jpeg", "camera", 5)
    back = cv2.imdecode(np.frombuffer(jpeg.data, np.uint8), cv2.IMREAD_COLOR)
    assert back.shape == (48, 64, 3)
    assert back[:, 40:, 2].mean() > 200 and back[:, :24].max() < 40
    depth = np.array([[1.5, 2.0, np.nan], [10.0, 0.25, 80.0]], np.float32)
    raw = _decode(RawImage, fx.depth_image(7, "camera", depth).encode())
    assert (raw.width, raw.height, raw.step, raw.encoding, raw.timestamp.nanos) == (3, 2, 12, "32FC1", 7)
    values = np.frombuffer(raw.data, "<f4").reshape(2, 3)
    assert np.array_equal(values, depth, equal_nan=True)
    with pytest.raises(ValueError, match="HxW"):
        fx.depth_image(0, "", np.zeros((2, 2, 2), np.float32))


def test_the_yaml_defaults_match_the_schema() -> None:
    # foxglove_node is not in params.NODES yet (README's parameter table would change): checked here
    from perception_nodes.params import check_value, load_defaults
    from perception_nodes.params import foxglove_node as schema

    defaults = load_defaults("foxglove_node")
    assert sorted(defaults) == sorted(p.name for p in schema.PARAMS)
    for param in schema.PARAMS:
        assert param.type is not None and param.description
        check_value(param, defaults[param.name])
    assert defaults["host"] == "127.0.0.1" and set(defaults["channels"]) == set(schema.CHANNELS)


# --- the node and a real client -------------------------------------------------------------------------
def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout} s: {what}"
        time.sleep(0.05)


def test_a_foxglove_client_receives_the_annotations_of_a_synthetic_frame(probe, ros_graph) -> None:
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Point32
    from harness import node
    from perception_msgs.msg import Detection, DetectionArray, Lane, LaneArray, Scene
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    from foxglove_client import FoxgloveClient
    from perception_nodes.core.image_codec import numpy_to_image

    port = _free_port()
    launcher = ros_graph({"nodes": [node("foxglove_node", "foxglove", parameters={"port": port}, restart="never")]})
    assert launcher.wait_for_log("foxglove", f"ws://127.0.0.1:{port}", timeout=30), launcher.logs("foxglove")
    header = Header(stamp=Time(sec=5, nanosec=250_000_000), frame_id="camera")

    def subscribed(client: FoxgloveClient, topic: str, ros_topic: str, msg_type: type, schema: str):
        channel = client.wait_for_channel(topic, timeout=15)
        assert channel["schemaName"] == schema, channel
        assert channel["encoding"] == ("json" if schema == "roadsense.Scene" else "protobuf"), channel
        sub = client.subscribe(channel["id"])
        pub = probe.publisher(ros_topic, msg_type)
        probe.wait_for_subscribers(pub, timeout=20)  # the node subscribes once a client watches the channel
        return sub, pub

    with FoxgloveClient("127.0.0.1", port) as client:
        assert client.subprotocol == "foxglove.sdk.v1"
        sub, detections = subscribed(client, "/perception/detections/annotations", "/perception/detections",
                                     DetectionArray, "foxglove.ImageAnnotations")
        detections.publish(DetectionArray(header=header, detections=[Detection(
            x_min=10.0, y_min=40.0, x_max=110.0, y_max=90.0, label="vehicle", category=CATEGORY_VEHICLE,
            score=0.87)]))
        _, msg = client.next_message(sub, timeout=15)
        assert (msg.timestamp.seconds, msg.timestamp.nanos) == (5, 250_000_000)  # the camera frame's stamp
        (loop,) = msg.points
        assert loop.type == fx.LINE_LOOP
        assert [(p.x, p.y) for p in loop.points] == [(10, 40), (110, 40), (110, 90), (10, 90)]
        assert [t.text for t in msg.texts] == ["vehicle 0.87"]

        lane_sub, lanes = subscribed(client, "/perception/lanes/annotations", "/perception/lanes", LaneArray,
                                     "foxglove.ImageAnnotations")
        line = [Point32(x=100.0, y=700.0), Point32(x=300.0, y=400.0)]
        lanes.publish(LaneArray(header=header, lanes=[Lane(points=line, position=-1)]))
        _, msg = client.next_message(lane_sub, timeout=15)
        assert [(p.type, [(q.x, q.y) for q in p.points]) for p in msg.points] == \
            [(fx.LINE_STRIP, [(100, 700), (300, 400)])]

        image_sub, images = subscribed(client, "/camera/image_raw/compressed", "/camera/image_raw", Image,
                                       "foxglove.CompressedImage")
        frame = np.full((48, 64, 3), (0, 0, 255), np.uint8)
        images.publish(numpy_to_image(frame, "bgr8", header))
        _, jpeg = client.next_message(image_sub, timeout=15)
        assert (jpeg.format, jpeg.frame_id, jpeg.timestamp.seconds) == ("jpeg", "camera", 5)
        back = cv2.imdecode(np.frombuffer(jpeg.data, np.uint8), cv2.IMREAD_COLOR)
        assert back.shape == (48, 64, 3) and back[..., 2].mean() > 200

        scene_sub, scenes = subscribed(client, "/perception/scene", "/perception/scene", Scene, "roadsense.Scene")
        scenes.publish(Scene(header=header, light_state=LIGHT_RED, nearest_distance_m=float("nan")))
        _, scene = client.next_message(scene_sub, timeout=15)
        assert (scene["light_status"], scene["stamp_ns"], scene["nearest_distance_m"]) == ("STOP", 5_250_000_000, None)

        client.unsubscribe(sub)  # no client left on the channel: the node lets go of the ROS topic
        _until(lambda: detections.get_subscription_count() == 0, 15, "foxglove_node still subscribes to detections")
    launcher.stop()
    assert launcher.wait_for_log("foxglove", "messages sent: camera 1, depth 0, hud 0, detections 1, objects 0, "
                                             "lanes 1, scene 1", timeout=10), launcher.logs("foxglove")


def test_with_mcap_path_the_node_writes_a_recording_foxglove_draws(probe, ros_graph, tmp_path) -> None:
    """The same channels into an MCAP file: foxglove.CompressedImage + foxglove.ImageAnnotations (protobuf, their
    FileDescriptorSet in the file) and the scene (JSON + JSON schema): Foxglove's Image panel draws it as is."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from harness import node
    from mcap.reader import make_reader
    from perception_msgs.msg import Detection, DetectionArray, Scene
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    from perception_nodes.core.image_codec import numpy_to_image

    path = tmp_path / "live.mcap"
    health = probe.subscribe("/diagnostics", DiagnosticArray, transform=lambda m: {
        kv.key: kv.value for s in m.status if s.name == "/foxglove" for kv in s.values})
    params = {"port": 0, "mcap_path": str(path), "channels": ["camera", "detections", "scene"]}
    launcher = ros_graph({"nodes": [node("foxglove_node", "foxglove", parameters=params, restart="never")]})
    assert launcher.wait_for_log("foxglove", f"writing them to {path}", timeout=30), launcher.logs("foxglove")
    header = Header(stamp=Time(sec=9, nanosec=1000), frame_id="camera")
    sent = {"/camera/image_raw": numpy_to_image(np.full((24, 32, 3), 200, np.uint8), "bgr8", header),
            "/perception/detections": DetectionArray(header=header, detections=[Detection(
                x_min=1.0, y_min=20.0, x_max=9.0, y_max=23.0, label="pedestrian", category=CATEGORY_PEDESTRIAN,
                score=0.5)]),
            "/perception/scene": Scene(header=header, light_state=LIGHT_RED)}
    for topic, msg in sent.items():
        pub = probe.publisher(topic, {"/camera/image_raw": Image}.get(topic, type(msg)))
        probe.wait_for_subscribers(pub, timeout=20)  # with a file every channel has a sink: all subscribed
        pub.publish(msg)
    _until(lambda: any(h.get("frames processed") == "3" for h in health.items), 20,
           f"foxglove_node's /diagnostics never counted 3 frames processed: {health.items[-1:]}")
    launcher.stop()
    assert launcher.wait_for_log("foxglove", f"{path} closed", timeout=10), launcher.logs("foxglove")

    got = {}
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if schema.encoding == "protobuf":
                pool = descriptor_pool.DescriptorPool()
                for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(file)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                got[channel.topic] = (schema.name, cls.FromString(message.data))
            else:
                assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
                got[channel.topic] = (schema.name, json.loads(message.data))
    assert {topic: name for topic, (name, _) in got.items()} == {
        "/camera/image_raw/compressed": "foxglove.CompressedImage",
        "/perception/detections/annotations": "foxglove.ImageAnnotations", "/perception/scene": "roadsense.Scene"}
    jpeg = got["/camera/image_raw/compressed"][1]
    assert (jpeg.format, jpeg.timestamp.seconds, jpeg.timestamp.nanos) == ("jpeg", 9, 1000)
    assert cv2.imdecode(np.frombuffer(jpeg.data, np.uint8), cv2.IMREAD_COLOR).shape == (24, 32, 3)
    boxes = got["/perception/detections/annotations"][1]
    assert [(p.x, p.y) for p in boxes.points[0].points] == [(1, 20), (9, 20), (9, 23), (1, 23)]
    assert boxes.texts[0].text == "pedestrian 0.50" and boxes.texts[0].position.y == 18  # 20 - 2
    assert got["/perception/scene"][1]["light_status"] == "STOP"


def test_a_taken_port_stops_the_node_naming_the_address(ros_graph) -> None:
    import socket

    from harness import node

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        launcher = ros_graph({"nodes": [node("foxglove_node", "foxglove", parameters={"port": port},
                                             restart="never")]})
        assert launcher.wait_for_state("foxglove", ("exited", "failed"), timeout=30), launcher.logs("foxglove")
    assert launcher.status()["foxglove"].exit_codes == (1,)
    assert any(f"cannot serve Foxglove on 127.0.0.1:{port}" in line for line in launcher.logs("foxglove")), \
        launcher.logs("foxglove")
