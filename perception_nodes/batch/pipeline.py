"""The whole perception pipeline in one process, frame after frame, as the graph's nodes run it (no DDS).

The cores are built from the graph's node parameters (config/<node>.yaml with the graph file's overrides)
through the same builders the nodes use; per frame: SGDepth, PINet on its road mask, the detection
pipeline (+ light hysteresis), fusion; the ego masks as the nodes apply them (`auto`: estimated from the
drive's first frames). `new_drive()` resets every piece of state that a frame leaves for the next (ego-mask
estimates, light tracks, object tracks), so a drive's results do not depend on what the process ran before.
`messages()` turns one frame's results into the messages the nodes publish (bag/messages.py).
Used by `perception batch` (each bag) and `perception bench graph` (the sequential baseline).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

NODES = ("sgdepth_node", "lane_node", "detection_node", "distance_node")
# the topics and types of `perception run`'s results bag (config/graphs/full.yaml's recorder), in order
RESULT_TOPICS = (
    ("/perception/depth_seg", "perception_msgs/msg/DepthSegmentation"),
    ("/perception/detections", "perception_msgs/msg/DetectionArray"),
    ("/perception/lanes", "perception_msgs/msg/LaneArray"),
    ("/perception/objects", "perception_msgs/msg/ObjectArray"),
    ("/perception/scene", "perception_msgs/msg/Scene"),
    ("/perception/frames_taken", "std_msgs/msg/Header"),
    ("/bag_player/time_reference", "sensor_msgs/msg/TimeReference"),
    ("/bag_player/done", "std_msgs/msg/Empty"),
)


def node_parameters(graph_file: Path, node: str) -> dict[str, Any]:
    """A node's parameters in the graph: its config/ defaults with the graph's overrides."""
    from perception_nodes.core.launcher import load_graph
    from perception_nodes.params import load_defaults

    specs = [n for n in load_graph(graph_file).nodes if n.executable == node or n.name == node]
    return {**load_defaults(node), **(specs[0].parameters if specs else {})}


@dataclass
class FrameResult:
    """One frame through every core: what the nodes would publish, and each stage's compute time."""

    depth: Any                 # depth.pipeline's result
    lanes: Any                 # lanes.pipeline.LaneResult
    detections: Any            # detection.detector.Detections (off the ego mask, lights smoothed)
    objects: list[Any]         # fusion.scene.FusedObject of the detections kept by distance_node
    kept: list[int]            # their indices in `detections`
    scene: Any                 # fusion.scene.SceneSummary
    stage_ms: dict[str, float] = field(default_factory=dict)  # depth_seg, lanes, detection, fusion


class SequentialBaseline:
    """The same models (weights, input sizes, thresholds as in the graph) called one after another
    per frame in one process, as the original script did, with the nodes' ego masks and temporal stages."""

    def __init__(self, graph_file: Path, threads: int) -> None:
        import torch

        from perception_nodes.depth.pipeline import DEFAULT_WEIGHTS, DepthSegPipeline, pipeline_config
        from perception_nodes.detection.detector import model_specs, pipeline_from_params
        from perception_nodes.lanes.pipeline import lane_detector

        torch.set_num_threads(threads)
        self.params = {node: node_parameters(graph_file, node) for node in NODES}
        depth_p, det_p = self.params["sgdepth_node"], self.params["detection_node"]
        self.depth = DepthSegPipeline.from_weights(
            Path(depth_p["weights"]) if depth_p["weights"] else DEFAULT_WEIGHTS,
            pipeline_config(depth_p))
        self.lanes = lane_detector(self.params["lane_node"])
        self.detection, self.warnings = pipeline_from_params(det_p)
        self.model_name = " + ".join(str(getattr(s.weights, "name", s.weights)).split("/")[-1]
                                     for s in model_specs(det_p))
        self.new_drive()

    def new_drive(self) -> None:
        """Forget everything a drive taught: a new bag starts as a freshly started graph does."""
        from perception_nodes.core.ego_mask import EgoMaskSource, is_auto, parse_ego_mask
        from perception_nodes.detection.lights import LightSmoother
        from perception_nodes.fusion.engine import FusionEngine, fusion_config

        det_p, lane_p, dist_p = (self.params[n] for n in ("detection_node", "lane_node", "distance_node"))
        self.detection_ego = EgoMaskSource(str(det_p["ego_mask"]), int(det_p["ego_mask_frames"]))
        self.lane_ego = EgoMaskSource(str(lane_p["ego_mask"]), int(lane_p["ego_mask_frames"]))
        self.detection.ego_mask = self.detection_ego.mask
        self.lanes.cfg.ego_mask = self.lane_ego.mask
        self.smooth_lights = (LightSmoother(det_p["hysteresis_frames"]) if self.detection.light_classifier is not None
                              and det_p["hysteresis_frames"] > 1 else None)
        self.fusion_ego = None if is_auto(dist_p["ego_mask"]) else parse_ego_mask(dist_p["ego_mask"])
        self.fusion = FusionEngine(fusion_config(dist_p))

    def __call__(self, t: float, bgr: Any) -> FrameResult:
        """One frame (stamp t [s], BGR image) through every stage, as the graph's nodes process it."""
        import numpy as np

        from perception_nodes.fusion.scene import FusedObject, LaneInfo

        stage_ms: dict[str, float] = {}
        t0 = time.perf_counter()
        depth = self.depth(bgr)
        t1 = time.perf_counter()
        if self.lane_ego.estimating:
            self.lane_ego.update(bgr)
            self.lanes.cfg.ego_mask = self.lane_ego.mask
        lanes = self.lanes.detect(bgr, depth.class_ids if self.params["lane_node"]["dynamic_roi"] else None)
        t2 = time.perf_counter()
        self.detection.check_image(bgr.shape[:2])
        if self.detection_ego.estimating:
            self.detection_ego.update(bgr)
            self.detection.ego_mask = self.detection_ego.mask
        dets = self.detection(bgr)
        if self.smooth_lights is not None:
            self.smooth_lights(dets)
        t3 = time.perf_counter()
        size = (bgr.shape[1], bgr.shape[0])
        kept = list(range(len(dets)))
        if self.fusion_ego is not None and kept:
            kept = [int(i) for i in np.flatnonzero(self.fusion_ego.keep_off_ego(dets.boxes, *size))]
        objects = [FusedObject(box=tuple(float(v) for v in dets.boxes[i]), category=int(dets.categories[i]),
                               label=dets.labels[i], score=float(dets.scores[i]),
                               light_state=int(dets.light_states[i]),
                               light_confidence=float(dets.light_confidences[i]), sign_type=int(dets.sign_types[i]))
                   for i in kept]
        use_lanes = self.params["distance_node"]["use_lanes"]
        lane_info = LaneInfo(ego_polygon=lanes.ego.polygon, ego_offset=float(lanes.ego.offset)) if use_lanes else None
        scene = self.fusion.process(t, objects, size, depth.depth, depth.class_ids, lane_info)
        t4 = time.perf_counter()
        stage_ms.update(depth_seg=(t1 - t0) * 1e3, lanes=(t2 - t1) * 1e3, detection=(t3 - t2) * 1e3,
                        fusion=(t4 - t3) * 1e3)
        return FrameResult(depth, lanes, dets, objects, kept, scene, stage_ms)

    def messages(self, header: Any, result: FrameResult, timings: bool = False) -> list[tuple[str, Any]]:
        """(topic, message) of one frame as the nodes publish them, in RESULT_TOPICS' order. `timings`
        False: every processing / latency figure 0, so the messages depend on the input and the
        configuration alone (the same bytes on every run); True: the measured ones (latency = the time
        from the frame's start to the end of that stage, the stages running one after another)."""
        from perception_nodes.bag import messages as build

        ms = result.stage_ms if timings else {stage: 0.0 for stage in result.stage_ms}
        depth_seg = build.depth_seg_message(header, result.depth)
        lanes = build.lane_array_message(header, result.lanes)
        detections = build.detection_array_message(header, self.model_name, result.detections, ms["detection"])
        depth_seg.processing_ms, lanes.processing_ms = ms["depth_seg"], ms["lanes"]
        objects = build.object_array_message(header, [detections.detections[i] for i in result.kept],
                                             result.objects, ms["fusion"])
        elapsed, stages = 0.0, []
        for stage in ("depth_seg", "lanes", "detection", "fusion"):
            elapsed += ms[stage]
            if stage != "lanes" or self.params["distance_node"]["use_lanes"]:
                stages.append(build.stage_latency(stage, elapsed, ms[stage]))
        order = [stages[i] for i in (2, 0, 1, 3)] if len(stages) == 4 else [stages[1], stages[0], stages[2]]
        scene = build.to_scene_msg(result.scene, header, order)  # as distance_node lists them
        return [("/perception/depth_seg", depth_seg), ("/perception/detections", detections),
                ("/perception/lanes", lanes), ("/perception/objects", objects), ("/perception/scene", scene)]
