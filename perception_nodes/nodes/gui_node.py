"""gui_node: camera frame + the same frame's results -> the annotated HUD frame (topic, MP4, live page).

In:  /camera/image_raw (sensor_msgs/Image), /perception/objects (ObjectArray), /perception/lanes (LaneArray),
     /perception/depth_seg (DepthSegmentation), /perception/scene (Scene); each result stream can be switched off.
Out: /perception/hud/image (bgr8, the source header; only while someone subscribes), optionally an MP4 file
     (video_path) and a live page on 127.0.0.1:live_port (0 = off).
Streams are paired by source stamp (core.stamp_sync), anchored on the image. detection_node's announcements
(/perception/frames_taken) say which frames results will come for: those are drawn once their results are
in, or known never to come, or, as a safety net, sync_timeout_s after the image (longer when results have
lately come later than that); then with what is there, marked PARTIAL. Frames the detector did not take get
no results: they are not drawn (counted), unless draw_untaken. Without announcements every frame waits as
a taken one.
ego_mask (the car's own hood / dashboard) is outlined faintly, and no result is drawn on it (objects by
core.ego_mask's box rule, lane points inside it); with ego_mask auto it is estimated from the first frames drawn.
A managed node (nodes/common.ManagedNode): configure builds the matcher and starts the live page, activate
subscribes and publishes; cleanup finishes the MP4 and stops the page.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from perception_msgs.msg import DepthSegmentation, LaneArray, ObjectArray, Scene
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from perception_nodes.bag.messages import objects_from_msg, scene_from_msg
from perception_nodes.core.ego_mask import EgoMask
from perception_nodes.core.image_codec import (
    image_to_bgr,
    image_to_numpy,
    numpy_to_image,
)
from perception_nodes.core.stamp_sync import MatchedFrame, StampMatcher
from perception_nodes.fusion.scene import FusedObject
from perception_nodes.hud.live import LiveServer, scene_state
from perception_nodes.hud.render import HudLanes, HudSegmentation, HudStyle, render_hud
from perception_nodes.nodes.common import (
    FRAMES_TAKEN_TOPIC,
    LATEST_ONLY,
    RESULTS,
    ManagedNode,
    Stopwatch,
    ego_mask_source,
    guarded,
    run_node,
    stamp_to_ns,
    update_ego_mask,
)
from perception_nodes.params import gui_node as schema

TOPICS = {"objects": ("perception/objects", ObjectArray), "lanes": ("perception/lanes", LaneArray),
          "depth_seg": ("perception/depth_seg", DepthSegmentation), "scene": ("perception/scene", Scene)}


def _points(points) -> np.ndarray:
    return np.array([[p.x, p.y] for p in points], np.float32).reshape(-1, 2)


def lanes_from_msg(msg: LaneArray) -> HudLanes:
    return HudLanes(lines=[(_points(lane.points), int(lane.position)) for lane in msg.lanes],
                    ego_polygon=_points(msg.ego_lane_polygon))


def segmentation_from_msg(msg: DepthSegmentation) -> HudSegmentation:
    ids = image_to_numpy(msg.class_ids) if msg.class_ids.width and msg.class_ids.height else None
    return HudSegmentation(class_ids=ids, sidewalk_polygons=[_points(p.points) for p in msg.sidewalk_polygons])


def off_ego(ego: EgoMask, objects: list[FusedObject] | None, lanes: HudLanes | None, width: int, height: int
            ) -> tuple[list[FusedObject] | None, HudLanes | None]:
    """The objects and lane points not on the ego mask (an upstream without the mask draws nothing on it)."""
    if objects:
        keep = ego.keep_off_ego(np.array([o.box for o in objects], np.float64), width, height)
        objects = [o for o, k in zip(objects, keep) if k]
    if lanes is not None:  # (render_hud clips the ego-lane fill to the outline)
        lines = [(pts[ego.points_off_ego(pts, width, height)], position) for pts, position in lanes.lines]
        lanes = HudLanes(lines=lines, ego_polygon=lanes.ego_polygon)
    return objects, lanes


class GuiNode(ManagedNode):
    NAME, SCHEMA = "gui_node", schema

    def configure(self, p: dict) -> None:
        self.ego = ego_mask_source(self, p)
        self.style = HudStyle(safe_zone_m=float(p["safe_zone_m"]))
        enabled = [name for name in TOPICS if p[f"use_{name}"]]
        self.matcher = StampMatcher(["image", *enabled], timeout_s=float(p["sync_timeout_s"]),
                                    max_pending=int(p["max_pending"]), anchor="image", in_order=True,
                                    announced_streams=enabled)
        self.draw_untaken = bool(p["draw_untaken"])
        self.counts = {"rendered": 0, "partial": 0, "no_image": 0, "skipped": 0, "untaken": 0}
        self.video_path, self.video_fps = str(p["video_path"]), float(p["video_fps"])
        self.writer: cv2.VideoWriter | None = None
        self._video_size: tuple[int, int] | None = None
        self.live: LiveServer | None = None
        if int(p["live_port"]):
            self.live = LiveServer(int(p["live_port"]), str(p["live_host"]), int(p["live_max_clients"]),
                                   int(p["jpeg_quality"]))
            self.live.start()
        self.enabled = enabled
        self.describe(video=self.video_path or "off", live_page=self.live.url if self.live else "off")
        live = self.live.url if self.live else "off"
        self.get_logger().info(f"rendering HUD: waiting for {enabled or 'nothing'} up to {p['sync_timeout_s']} s; "
                               f"video {self.video_path or 'off'}; live page {live}")

    def activate(self, p: dict) -> None:
        self.pub = self.create_publisher(Image, "perception/hud/image", RESULTS)
        self.create_subscription(Image, "camera/image_raw", self.on_image, LATEST_ONLY)
        self.create_subscription(Header, FRAMES_TAKEN_TOPIC, self.on_taken, RESULTS)
        for name in self.enabled:
            topic, kind = TOPICS[name]
            self.create_subscription(kind, topic, self._result_callback(name, topic), RESULTS)
        self.create_timer(0.02, self.on_timer)

    def _result_callback(self, name: str, topic: str):
        @guarded(topic)
        def callback(self: "GuiNode", msg: Any) -> None:
            self._handle(self.matcher.add(name, stamp_to_ns(msg.header.stamp), msg))

        return lambda msg: callback(self, msg)

    @guarded("camera/image_raw")
    def on_image(self, msg: Image) -> None:
        self.health.frame_in()
        frame = image_to_bgr(msg)  # decode now: a bad image is dropped here, not at render time
        self._handle(self.matcher.add("image", stamp_to_ns(msg.header.stamp), (msg.header, frame)))

    @guarded(FRAMES_TAKEN_TOPIC)
    def on_taken(self, msg: Header) -> None:
        self._handle(self.matcher.announce(stamp_to_ns(msg.stamp)))

    def on_timer(self) -> None:
        self._handle(self.matcher.expire())

    def _handle(self, frames: list[MatchedFrame]) -> None:
        for frame in frames:
            if "image" not in frame.items:
                self.counts["no_image"] += 1  # results of a frame the camera topic skipped
                continue
            if frame.untaken and not self.draw_untaken:
                self.counts["untaken"] += 1
                self.health.skip()
                continue
            try:
                self._render(frame)
            except Exception as error:  # a malformed result must not stop the HUD
                self._bad_messages = getattr(self, "_bad_messages", 0) + 1
                self.get_logger().error(f"could not render frame {frame.stamp_ns} "
                                        f"({type(error).__name__}: {error})")

    def _wanted(self) -> bool:
        return self.pub.get_subscription_count() > 0 or bool(self.video_path) or self.live is not None

    def _render(self, frame: MatchedFrame) -> None:
        if not self._wanted():
            self.counts["skipped"] += 1
            return
        header, image = frame.items["image"]
        items = frame.items
        scene_msg = items.get("scene")
        ego = update_ego_mask(self, self.ego, image)
        with Stopwatch() as sw:
            objects = objects_from_msg(items["objects"]) if "objects" in items else None
            lanes = lanes_from_msg(items["lanes"]) if "lanes" in items else None
            if ego is not None:
                objects, lanes = off_ego(ego, objects, lanes, image.shape[1], image.shape[0])
            hud = render_hud(
                image, objects, scene_from_msg(scene_msg) if scene_msg is not None else None, lanes,
                segmentation_from_msg(items["depth_seg"]) if "depth_seg" in items else None,
                missing=frame.missing, info=self._info(frame, scene_msg), style=self.style,
                ego_outline=ego.pixel_polygon(image.shape[1], image.shape[0]) if ego is not None else None)
        self.counts["rendered"] += 1
        self.counts["partial"] += int(bool(frame.missing))
        self.health.done(sw.ms)
        # video and live page before the topic: a HUD seen on the topic is in the MP4 too (a Ctrl-C that
        # raised KeyboardInterrupt between publishing and writing left the last published frame out)
        self._write_video(hud)
        if self.live is not None:
            latency = {s.stage: float(s.latency_ms) for s in scene_msg.latency} if scene_msg is not None else {}
            latency["render"] = sw.ms
            self.live.update(hud, scene_state(scene_from_msg(scene_msg) if scene_msg is not None else None,
                                              frame.stamp_ns, frame.missing, latency))
        if self.pub.get_subscription_count() > 0:
            self.pub.publish(numpy_to_image(hud, "bgr8", header))

    @staticmethod
    def _info(frame: MatchedFrame, scene: Scene | None) -> str:
        text = f"stamp {frame.stamp_ns * 1e-9:.3f}"
        fusion = [s for s in scene.latency if s.stage == "fusion"] if scene is not None else []
        if fusion and math.isfinite(fusion[0].latency_ms) and fusion[0].latency_ms < 1e5:
            text += f"  fusion +{fusion[0].latency_ms:.0f} ms"
        return text

    def _write_video(self, hud: np.ndarray) -> None:
        if not self.video_path:
            return
        h, w = hud.shape[:2]
        if self.writer is None:
            Path(self.video_path).parent.mkdir(parents=True, exist_ok=True)
            self.writer = cv2.VideoWriter(self.video_path, cv2.VideoWriter_fourcc(*"mp4v"), self.video_fps, (w, h))
            if not self.writer.isOpened():
                self.get_logger().error(f"cannot write video {self.video_path}; video off")
                self.video_path, self.writer = "", None
                return
            self._video_size = (w, h)
        if (w, h) != self._video_size:  # an MP4 has one frame size
            self.counts["skipped"] += 1
            return
        self.writer.write(hud)

    def release(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
        if self.live is not None:
            self.live.stop()
        c = self.counts
        self.get_logger().info(f"HUD frames: {c['rendered']} rendered ({c['partial']} partial), "
                               f"{c['skipped']} skipped (no viewer / size change), {c['untaken']} not taken by "
                               f"detection_node, not drawn; {c['no_image']} results "
                               f"without image; {self.matcher.dropped_late} late result(s) dropped")


def main(args: list[str] | None = None) -> int:
    return run_node(GuiNode, args, "gui_node")


if __name__ == "__main__":
    sys.exit(main())
