"""detection_node: YOLOv5 objects + traffic signs and traffic-light colours for each camera frame.

In:  /camera/image_raw (sensor_msgs/Image, latest only).
Out: /perception/detections (perception_msgs/DetectionArray, the source frame's header);
     /perception/frames_taken (std_msgs/Header of each frame, as it starts on it: the frames that
     sgdepth_node and lane_node with follow_frames process);
     /perception/detections/debug (sensor_msgs/Image bgr8), only while someone subscribes.
One model with all classes (mode single) or two models, objects + signs (mode two_models).
Detections on the ego vehicle (ego_mask: the car's own hood / dashboard, core.ego_mask's box rule) are
dropped before anything is published; with ego_mask auto the mask is estimated from the first frames
(none until then) and logged once as a polygon spec.
A managed node (nodes/common.ManagedNode): configure loads the weights and builds the pipeline, activate
subscribes and publishes. Missing, unreadable or mismatched weights fail configure with an error naming the
file, the parameter and what was expected (with autostart, the default, the node exits 1); a second stage
that does not load is a warning saying the same, and is off. An image of an aspect ratio the network input
cannot take (e.g. 10000x10) is dropped with a message saying its size and the supported range; the node
lives on. The thresholds
(conf_*, iou_*, *_candidate_conf, *_refiner_conf) may be set at run time and apply from the next
frame; the other parameters are read-only.

    detection_node --ros-args -p mode:=single -p conf_objects:=0.4
    ros2 param set /detection_node pedestrian_refiner_conf 0.6
"""
from __future__ import annotations

import sys

from perception_msgs.msg import DetectionArray
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from perception_nodes.bag.messages import detection_array_message
from perception_nodes.core.image_codec import image_to_bgr, numpy_to_image
from perception_nodes.nodes.common import (
    FRAMES_TAKEN_TOPIC,
    LATEST_ONLY,
    RESULTS,
    ManagedNode,
    Stopwatch,
    ego_mask_source,
    guarded,
    run_node,
    update_ego_mask,
)
from perception_nodes.params import detection_node as schema


class DetectionNode(ManagedNode):
    NAME, SCHEMA = "detection_node", schema

    def configure(self, p: dict) -> None:
        self.ego = ego_mask_source(self, self.p)  # a bad spec fails configure before the weights load
        import torch

        from perception_nodes.detection.detector import (
            model_specs,
            pipeline_from_params,
        )

        torch.set_num_threads(self.p["threads"])
        specs = model_specs(self.p)
        self.pipeline, warnings = pipeline_from_params(self.p)
        for warning in warnings:
            self.get_logger().warning(warning)
        self.smooth_lights = None
        if self.pipeline.light_classifier is not None and self.p["hysteresis_frames"] > 1:
            from perception_nodes.detection.lights import LightSmoother

            self.smooth_lights = LightSmoother(self.p["hysteresis_frames"])
        self.add_on_set_parameters_callback(self._on_set)
        self.model_name = " + ".join(str(getattr(s.weights, "name", s.weights)).split("/")[-1] for s in specs)
        backend = ", ".join(sorted({str(d.runner) for d in self.pipeline.detectors}))
        self.describe(weights=self.model_name, backend=backend)
        self.frames = 0
        sizes = ", ".join(f"{d.input_hw[1]}x{d.input_hw[0]}" for d in self.pipeline.detectors)
        self.get_logger().info(f"detecting with {self.model_name} at input {sizes} ({backend})")

    def activate(self, p: dict) -> None:
        self.pub = self.create_publisher(DetectionArray, "perception/detections", RESULTS)
        self.debug_pub = self.create_publisher(Image, "perception/detections/debug", RESULTS)
        self.taken_pub = self.create_publisher(Header, FRAMES_TAKEN_TOPIC, RESULTS)
        self.sub = self.create_subscription(Image, "camera/image_raw", self._on_image, LATEST_ONLY)

    def _on_set(self, params: list):
        """Thresholds apply from the next frame on (the others are read-only)."""
        from rcl_interfaces.msg import SetParametersResult

        from perception_nodes.detection.detector import thresholds_from_params

        p = {**self.p, **{q.name: q.value for q in params}}
        try:
            thresholds_from_params(self.pipeline, p)
        except (ValueError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self.p = p
        self.get_logger().info("thresholds now " + ", ".join(f"{q.name} {q.value}" for q in params))
        return SetParametersResult(successful=True)

    @guarded("camera/image_raw")
    def _on_image(self, msg: Image) -> None:
        self.health.frame_in()
        with Stopwatch() as sw:
            image = image_to_bgr(msg)
            self.pipeline.check_image(image.shape[:2])  # before the frame is announced to the followers
            self.taken_pub.publish(msg.header)  # before the network: the followers start on it in parallel
            if self.ego.estimating:
                self.pipeline.ego_mask = update_ego_mask(self, self.ego, image)
            dets = self.pipeline(image)  # without the boxes on the ego mask
            if self.smooth_lights is not None:
                self.smooth_lights(dets)
        out = detection_array_message(msg.header, self.model_name, dets, sw.ms)
        self.pub.publish(out)
        self.frames += 1
        self.health.done(sw.ms)
        if self.debug_pub.get_subscription_count() > 0:
            from perception_nodes.detection.draw import draw_detections

            self.debug_pub.publish(numpy_to_image(draw_detections(image, dets), "bgr8", msg.header))


def main(args: list[str] | None = None) -> int:
    return run_node(DetectionNode, args, "detection_node")


if __name__ == "__main__":
    sys.exit(main())
