"""foxglove_node: the graph's topics live in the Foxglove app, over the Foxglove WebSocket protocol (foxglove-sdk).

In:  camera/image_raw (sensor_msgs/Image), perception/depth_seg (DepthSegmentation), perception/hud/image (Image),
     perception/detections (DetectionArray), perception/objects (ObjectArray), perception/lanes (LaneArray),
     perception/scene (Scene); each only while a Foxglove client subscribes to its channel (checked every
     SYNC_PERIOD_S), so an unwatched node costs the graph nothing (gui_node renders the HUD topic only for
     a subscriber).
Out: a WebSocket server on host:port (127.0.0.1:8765 by default) with one channel per `channels` entry, named
     after the resolved ROS topic: <camera/image_raw>/compressed (foxglove.CompressedImage, JPEG of
     jpeg_quality), <perception/depth> (foxglove.RawImage 32FC1 [m], the depth of depth_seg),
     <perception/hud/image>/compressed (JPEG), <perception/detections|objects|lanes>/annotations
     (foxglove.ImageAnnotations in pixels of the camera image, its stamp: the Image panel draws them on the
     frame they belong to), <perception/scene> (JSON, schema roadsense.Scene). Conversions:
     perception_nodes/hud/foxglove.py. With mcap_path the same channels also go into an MCAP file (every
     channel then has a sink, so every topic is subscribed): a recording that opens in Foxglove with the
     camera images, the annotations drawn on them and the scene.
"""
from __future__ import annotations

import sys
from typing import Any, Callable

import numpy as np
from perception_msgs.msg import DepthSegmentation, DetectionArray, LaneArray, ObjectArray, Scene
from rclpy.node import Node
from sensor_msgs.msg import Image

from perception_nodes.bag.messages import objects_from_msg, scene_from_msg, to_fused
from perception_nodes.core.image_codec import image_to_bgr, image_to_numpy
from perception_nodes.hud import foxglove as fx
from perception_nodes.hud.live import is_loopback
from perception_nodes.nodes.common import (
    LATEST_ONLY,
    RESULTS,
    Stopwatch,
    attach_health,
    declare_parameters,
    guarded,
    run_node,
    stamp_to_ns,
)
from perception_nodes.params import foxglove_node as schema

SYNC_PERIOD_S = 0.2  # how often the ROS subscriptions follow the Foxglove clients' subscriptions


def _points(points) -> np.ndarray:
    return np.array([[p.x, p.y] for p in points], np.float64).reshape(-1, 2)


class Stream:
    """One Foxglove channel and the ROS topic that feeds it (subscribed while the channel has a client)."""

    def __init__(self, name: str, topic: str, msg_type: type, qos: Any, channel: Any,
                 convert: Callable[[Any], Any]) -> None:
        self.name, self.topic, self.msg_type, self.qos = name, topic, msg_type, qos
        self.channel, self.convert = channel, convert
        self.subscription = None
        self.sent = 0


class FoxgloveNode(Node):
    def __init__(self) -> None:
        super().__init__("foxglove_node")
        p = declare_parameters(self, "foxglove_node", schema.PARAMS, live=schema.LIVE)
        import foxglove

        self.quality = int(p["jpeg_quality"])
        host = str(p["host"])
        self.fox_context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=self.get_fully_qualified_name(), host=host, port=int(p["port"]),
                                                context=self.fox_context,
                                                message_backlog_size=int(p["message_backlog"]))
        except RuntimeError as error:  # the port taken, a bad address: say which
            raise RuntimeError(f"cannot serve Foxglove on {host}:{p['port']}: {error}") from None
        self.url = f"ws://{host}:{self.server.port}"
        self.mcap_path = str(p["mcap_path"])
        self.mcap = foxglove.open_mcap(self.mcap_path, context=self.fox_context) if self.mcap_path else None
        self.streams = [self._stream(name) for name in dict.fromkeys(p["channels"])]
        attach_health(self, p, url=self.url, channels=", ".join(s.channel.topic() for s in self.streams))
        self.create_timer(SYNC_PERIOD_S, self.sync_subscriptions)
        if not is_loopback(host):
            self.get_logger().warning(f"the Foxglove server listens on {host or 'every interface'}: anyone who can "
                                      "reach this machine sees the camera and the results (no authentication); "
                                      "bind 127.0.0.1 unless you mean it")
        self.get_logger().info(f"serving Foxglove WebSocket on {self.url}: "
                               f"{', '.join(s.channel.topic() for s in self.streams)}"
                               + (f"; writing them to {self.mcap_path}" if self.mcap else ""))

    def _resolved(self, topic: str) -> str:
        return self.resolve_topic_name(topic)

    def _stream(self, name: str) -> Stream:
        from foxglove import Channel, Schema
        from foxglove.channels import CompressedImageChannel, ImageAnnotationsChannel, RawImageChannel

        ctx = self.fox_context
        if name == "camera":
            return Stream(name, "camera/image_raw", Image, LATEST_ONLY,
                          CompressedImageChannel(self._resolved("camera/image_raw") + "/compressed", context=ctx),
                          self._jpeg)
        if name == "hud":
            return Stream(name, "perception/hud/image", Image, LATEST_ONLY,
                          CompressedImageChannel(self._resolved("perception/hud/image") + "/compressed",
                                                 context=ctx), self._jpeg)
        if name == "depth":
            return Stream(name, "perception/depth_seg", DepthSegmentation, LATEST_ONLY,
                          RawImageChannel(self._resolved("perception/depth"), context=ctx), self._depth)
        if name == "scene":
            channel = Channel(self._resolved("perception/scene"), message_encoding="json", context=ctx,
                              schema=Schema(name=fx.SCENE_SCHEMA["title"], encoding="jsonschema",
                                            data=fx.scene_schema_bytes()))
            return Stream(name, "perception/scene", Scene, RESULTS, channel, self._scene)
        kinds = {"detections": (DetectionArray, self._detections), "objects": (ObjectArray, self._objects),
                 "lanes": (LaneArray, self._lanes)}
        msg_type, convert = kinds[name]
        topic = f"perception/{name}"
        return Stream(name, topic, msg_type, RESULTS,
                      ImageAnnotationsChannel(self._resolved(topic) + "/annotations", context=ctx), convert)

    # --- message -> Foxglove -------------------------------------------------------------------------
    def _jpeg(self, msg: Image) -> Any:
        return fx.jpeg_image(stamp_to_ns(msg.header.stamp), msg.header.frame_id, image_to_bgr(msg), self.quality)

    @staticmethod
    def _depth(msg: DepthSegmentation) -> Any:
        if msg.depth.encoding != "32FC1":
            raise ValueError(f"depth encoding {msg.depth.encoding!r}, expected 32FC1")
        return fx.depth_image(stamp_to_ns(msg.header.stamp), msg.header.frame_id, image_to_numpy(msg.depth))

    @staticmethod
    def _detections(msg: DetectionArray) -> Any:
        boxes = [to_fused(d) for d in msg.detections]
        return fx.annotations_message(fx.boxes_annotations(stamp_to_ns(msg.header.stamp), boxes))

    @staticmethod
    def _objects(msg: ObjectArray) -> Any:
        return fx.annotations_message(fx.boxes_annotations(stamp_to_ns(msg.header.stamp), objects_from_msg(msg),
                                                           tracked=True))

    @staticmethod
    def _lanes(msg: LaneArray) -> Any:
        lines = [(_points(lane.points), int(lane.position)) for lane in msg.lanes]
        return fx.annotations_message(fx.lane_annotations(stamp_to_ns(msg.header.stamp), lines,
                                                          _points(msg.roi_polygon), _points(msg.ego_lane_polygon)))

    @staticmethod
    def _scene(msg: Scene) -> dict[str, Any]:
        latency = {s.stage: float(s.latency_ms) for s in msg.latency}
        return fx.scene_json(scene_from_msg(msg), stamp_to_ns(msg.header.stamp), latency)

    # --- ROS subscriptions follow the Foxglove subscriptions ------------------------------------------
    def _callback(self, stream: Stream) -> Callable[[Any], None]:
        @guarded(stream.topic)
        def callback(self: "FoxgloveNode", msg: Any) -> None:
            self.health.frame_in()
            with Stopwatch() as sw:
                stream.channel.log(stream.convert(msg))
            self.health.done(sw.ms)
            stream.sent += 1

        return lambda msg: callback(self, msg)

    def sync_subscriptions(self) -> None:
        for stream in self.streams:
            watched = stream.channel.has_sinks()
            if watched and stream.subscription is None:
                stream.subscription = self.create_subscription(stream.msg_type, stream.topic, self._callback(stream),
                                                               stream.qos)
                self.get_logger().info(f"{stream.channel.topic()}: a client subscribed; "
                                       f"subscribing to {self._resolved(stream.topic)}")
            elif not watched and stream.subscription is not None:
                self.destroy_subscription(stream.subscription)
                stream.subscription = None
                self.get_logger().info(f"{stream.channel.topic()}: no client left; "
                                       f"unsubscribed from {self._resolved(stream.topic)}")
        if all(s.subscription is None for s in self.streams):
            self.health.last_input = None  # nobody watching: no input is expected, nothing is stale

    def close(self) -> None:
        self.server.stop()
        if self.mcap is not None:
            self.mcap.close()  # the summary and footer: a complete file
            self.mcap = None
        sent = ", ".join(f"{s.name} {s.sent}" for s in self.streams)
        written = f"; {self.mcap_path} closed" if self.mcap_path else ""
        self.get_logger().info(f"Foxglove server {self.url} stopped; messages sent: {sent}{written}")


def main(args: list[str] | None = None) -> int:
    return run_node(FoxgloveNode, args, "foxglove_node")


if __name__ == "__main__":
    sys.exit(main())
