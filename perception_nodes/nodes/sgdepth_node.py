"""sgdepth_node: camera image -> metric depth + Cityscapes train ids + road / sidewalk polygons.

In:  /camera/image_raw (sensor_msgs/Image, latest-only; with follow_frames a few queued, and only the
     frames announced on /perception/frames_taken (std_msgs/Header, by detection_node) are processed)
Out: /perception/depth_seg (perception_msgs/DepthSegmentation, one message per processed frame,
     the source header), and, only while someone subscribes, /perception/depth (32FC1 m),
     /perception/segmentation (mono8 train ids) and /perception/depth_seg/debug (bgr8).
A managed node (nodes/common.ManagedNode): configure loads the weights and builds the pipeline, activate
subscribes and publishes. A missing or mismatched weights file fails configure with a message naming it
(with autostart, the default, the node exits 1); a bad image message is logged and dropped.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from perception_msgs.msg import DepthSegmentation
from sensor_msgs.msg import Image

from perception_nodes.bag.messages import depth_seg_message
from perception_nodes.core.image_codec import image_to_bgr, numpy_to_image
from perception_nodes.models.weights_file import for_parameter
from perception_nodes.nodes.common import (
    RESULTS,
    ManagedNode,
    followed_summary,
    guarded,
    run_node,
    subscribe_camera,
)
from perception_nodes.params import sgdepth_node as schema


class SgdepthNode(ManagedNode):
    NAME, SCHEMA = "sgdepth_node", schema

    def configure(self, p: dict) -> None:
        import torch  # heavy imports after the parameters are known to be valid

        from perception_nodes.depth.pipeline import (
            DEFAULT_WEIGHTS,
            DepthSegPipeline,
            pipeline_config,
        )

        torch.set_num_threads(int(p["threads"]))
        weights = Path(p["weights"]) if p["weights"] else DEFAULT_WEIGHTS
        cfg = pipeline_config(p)
        with for_parameter("weights", weights, "an SGDepth checkpoint: a roadsense bundle or the published model.pth"):
            self.pipeline = DepthSegPipeline.from_weights(weights, cfg)  # raises naming the file
        self.describe(weights=weights, backend=str(self.pipeline.runner))
        self.frames = 0
        width, height = self.pipeline.input_size
        self.get_logger().info(f"SGDepth from {weights} ({self.pipeline.runner}), input {width}x{height}, "
                               f"scale {cfg.scale_method} (fixed factor {self.pipeline.fixed_factor:.3f})")

    def activate(self, p: dict) -> None:
        self.pub = self.create_publisher(DepthSegmentation, "perception/depth_seg", RESULTS)
        self.pub_depth = self.create_publisher(Image, "perception/depth", RESULTS)
        self.pub_seg = self.create_publisher(Image, "perception/segmentation", RESULTS)
        self.pub_debug = self.create_publisher(Image, "perception/depth_seg/debug", RESULTS)
        self.gate = subscribe_camera(self, self.on_image, bool(p["follow_frames"]))

    @guarded("camera/image_raw")
    def on_image(self, msg: Image) -> None:
        bgr = image_to_bgr(msg)  # ImageFormatError on a bad encoding / buffer
        result = self.pipeline(bgr)  # ValueError on a too-small image
        out = depth_seg_message(msg.header, result)
        self.pub.publish(out)
        self.frames += 1
        self.health.done(out.processing_ms)
        self._publish_viewers(msg, bgr, result, out)

    def _publish_viewers(self, msg: Image, bgr: np.ndarray, result, out: DepthSegmentation) -> None:
        """Viewer copies only while someone looks (encoding the debug image costs milliseconds)."""
        if self.pub_depth.get_subscription_count() > 0:
            self.pub_depth.publish(out.depth)
        if self.pub_seg.get_subscription_count() > 0:
            self.pub_seg.publish(out.class_ids)
        if self.pub_debug.get_subscription_count() > 0:
            from perception_nodes.depth.visualize import debug_image

            self.pub_debug.publish(numpy_to_image(debug_image(bgr, result), "bgr8", msg.header))

    def release(self) -> None:
        self.get_logger().info(f"frames: {self.frames} processed{followed_summary(getattr(self, 'gate', None))}")


def main(args: list[str] | None = None) -> int:
    return run_node(SgdepthNode, args, "sgdepth_node")


if __name__ == "__main__":
    sys.exit(main())
