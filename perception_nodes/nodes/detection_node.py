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
Missing, unreadable or mismatched weights: the node exits 1 with an error naming the file, the parameter
and what was expected (a second stage that does not load is a warning saying the same, and is off). An
image of an aspect ratio the network input cannot take (e.g. 10000x10) is dropped with a message saying
its size and the supported range; the node lives on. The thresholds
(conf_*, iou_*, *_candidate_conf, *_refiner_conf) may be set at run time and apply from the next
frame; the other parameters are read-only.

    detection_node --ros-args -p mode:=single -p conf_objects:=0.4
    ros2 param set /detection_node pedestrian_refiner_conf 0.6
"""
from __future__ import annotations

import sys

from perception_msgs.msg import Detection, DetectionArray
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from perception_nodes import classes
from perception_nodes.core.image_codec import image_to_bgr, numpy_to_image
from perception_nodes.nodes.common import (
    FRAMES_TAKEN_TOPIC,
    LATEST_ONLY,
    RESULTS,
    Stopwatch,
    attach_health,
    declare_parameters,
    ego_mask_source,
    guarded,
    run_node,
    update_ego_mask,
)
from perception_nodes.params import detection_node as schema


class DetectionNode(Node):
    def __init__(self) -> None:
        super().__init__("detection_node")
        self.p = declare_parameters(self, "detection_node", schema.PARAMS, live=schema.LIVE)
        self.ego = ego_mask_source(self, self.p)  # a bad spec stops the node before the weights load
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
        attach_health(self, self.p, weights=self.model_name, backend="torch")
        self.pub = self.create_publisher(DetectionArray, "perception/detections", RESULTS)
        self.debug_pub = self.create_publisher(Image, "perception/detections/debug", RESULTS)
        self.taken_pub = self.create_publisher(Header, FRAMES_TAKEN_TOPIC, RESULTS)
        self.sub = self.create_subscription(Image, "camera/image_raw", self._on_image, LATEST_ONLY)
        self.frames = 0
        sizes = ", ".join(f"{d.input_hw[1]}x{d.input_hw[0]}" for d in self.pipeline.detectors)
        self.get_logger().info(f"detecting with {self.model_name} at input {sizes}")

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
        out = DetectionArray(header=msg.header, model=self.model_name, processing_ms=float(sw.ms))
        out.detections = [self._to_msg(dets, i) for i in range(len(dets))]
        self.pub.publish(out)
        self.frames += 1
        self.health.done(sw.ms)
        if self.debug_pub.get_subscription_count() > 0:
            from perception_nodes.detection.draw import draw_detections

            self.debug_pub.publish(numpy_to_image(draw_detections(image, dets), "bgr8", msg.header))

    @staticmethod
    def _to_msg(dets, i: int) -> Detection:
        x0, y0, x1, y1 = (float(v) for v in dets.boxes[i])
        label = dets.labels[i]
        return Detection(
            x_min=x0, y_min=y0, x_max=x1, y_max=y1, class_id=int(dets.class_ids[i]), label=label,
            category=classes.category_of_class(label), score=float(dets.scores[i]),
            light_state=int(dets.light_states[i]), light_confidence=float(dets.light_confidences[i]),
            sign_type=classes.sign_type_of_class(label))


def main(args: list[str] | None = None) -> int:
    return run_node(DetectionNode, args, "detection_node")


if __name__ == "__main__":
    sys.exit(main())
