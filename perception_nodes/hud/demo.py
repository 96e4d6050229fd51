"""A HUD frame from the synthetic world's ground truth (`perception hud-demo`; docs/hud_example.png).

The world's boxes stand in for the detector and its depth / class ids for SGDepth; the fusion core and
the renderer are the real ones, so the picture shows exactly what gui_node draws for such inputs.
"""
from __future__ import annotations

import numpy as np

from perception_nodes.fusion.engine import FusionEngine
from perception_nodes.fusion.scene import FusedObject, LaneInfo
from perception_nodes.hud.render import HudLanes, HudSegmentation, render_hud


def fused_objects(frame) -> list[FusedObject]:
    """ObjectGT -> detections as the detector would give them (no distance yet)."""
    return [FusedObject(box=tuple(float(v) for v in o.box), category=int(o.category), label=o.label,
                        light_state=int(o.light_state), light_confidence=1.0 if o.light_state else 0.0,
                        sign_type=int(o.sign_type)) for o in frame.objects]


def hud_lanes(frame) -> HudLanes:
    return HudLanes(lines=[(np.asarray(l.points_px, np.float32), int(l.position)) for l in frame.lanes],
                    ego_polygon=np.asarray(frame.ego_lane_polygon, np.float32))


def demo_frame(seed: int, index: int, fps: float = 10.0) -> np.ndarray:
    """Fuse frames 0..index of Drive(seed) and return the HUD of the last one."""
    from perception_nodes.synth import Drive

    engine = FusionEngine()
    drive = Drive(seed, fps=fps)
    for i, frame in enumerate(drive.frames(index + 1)):
        objects = fused_objects(frame)
        size = (frame.image.shape[1], frame.image.shape[0])
        lanes = LaneInfo(ego_polygon=np.asarray(frame.ego_lane_polygon, np.float32))
        scene = engine.process(i / fps, objects, size, frame.depth, frame.class_ids, lanes)
    info = f"synth drive {seed} #{index}, GT inputs"
    return render_hud(frame.image, objects, scene, hud_lanes(frame), HudSegmentation(class_ids=frame.class_ids),
                      info=info)
