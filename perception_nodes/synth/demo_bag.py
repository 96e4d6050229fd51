"""The bundled demo drive: a rosbag2 MCAP of synthetic drives, with its ground truth beside it.

The drive is a few segments, each a continuous synth.Drive chosen (by cheap low-resolution
previews) to show something: a city stretch with traffic lights that change, pedestrians and
signs; a lead vehicle that the ego closes in on; an unmarked road. Frames are JPEG
CompressedImage on /camera/image_raw/compressed (+ CameraInfo on /camera/camera_info) with
continuous stamps. The ground truth (<out>_gt.json) holds per frame: stamp, segment, boxes with
labels / light state / sign type / true distance / track id, lane polylines, ego-lane polygon,
road and sidewalk outlines (polygons of the class-id masks, simplified to 2 px).
"""
from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from perception_nodes.bag.footage import (
    IMAGE_TOPIC,
    INFO_TOPIC,
    START_NS,
    camera_info_message,
    header_message,
)
from perception_nodes.bag.types import typestore
from perception_nodes.bag.writer import BagWriter
from perception_nodes.classes import CATEGORY_VEHICLE, ROAD, SIDEWALK
from perception_nodes.core.frame_sources import Intrinsics
from perception_nodes.synth.camera import CameraModel
from perception_nodes.synth.drive import Drive

CANDIDATES_PER_SEGMENT = 40
PREVIEW_SAMPLES = 8
TOO_CLOSE_M = 6.0  # a vehicle nearer than this in front of the camera looks like a crash
GT_FORMAT = "roadsense-demo-gt/1"


@dataclass
class Segment:
    name: str
    drive_seed: int
    first_frame: int
    frames: int
    shows: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)


# -- choosing drives -----------------------------------------------------------------------
def _features(frames: list[Any]) -> set[str]:
    """What a few preview frames of one drive show."""
    found: set[str] = set()
    states = {o.light_state for f in frames for o in f.objects if o.kind == "traffic_light" and o.occlusion < 0.5}
    if len(states - {0}) >= 2:
        found.add("lights changing")
    if states - {0}:
        found.add("traffic lights")
    if any(o.kind == "sign" for f in frames for o in f.objects):
        found.add("signs")
    if any(o.kind == "person" for f in frames for o in f.objects):
        found.add("pedestrians")
    if all(f.meta.get("unmarked") for f in frames):
        found.add("unmarked road")
    elif all(f.lanes for f in frames):
        found.add("marked lanes")
    if frames[0].meta.get("time_of_day") in ("dusk", "night"):
        found.add("low light")
    if _lead_closing(frames):
        found.add("lead vehicle approaching")
    if any(d < TOO_CLOSE_M for f in frames for d in _central_vehicles(f).values()):
        found.add("vehicle too close")
    return found


def _central_vehicles(frame: Any) -> dict[int, float]:
    """track id -> distance of the vehicles near the image centre (in or near the ego lane)."""
    width = frame.image.shape[1]
    return {o.track_id: o.distance_m for o in frame.objects if o.category == CATEGORY_VEHICLE
            and abs((o.box[0] + o.box[2]) / 2 - width / 2) < 0.12 * width}


def _lead_closing(frames: list[Any]) -> bool:
    """A vehicle near the image centre whose distance shrinks by a third and ends within 25 m."""
    first, last = _central_vehicles(frames[0]), _central_vehicles(frames[-1])
    return any(last[t] < 25.0 and last[t] < 0.67 * first[t] for t in first.keys() & last.keys())


# name -> (required, nice to have): a drive lacking a required feature is taken only if no
# candidate has them all (and the gap is reported in the ground truth's segment "missing")
SEGMENT_WANTS = {
    "city": (["marked lanes", "lights changing", "pedestrians"], ["signs"]),
    "approach": (["marked lanes", "lead vehicle approaching"], ["low light", "signs"]),
    "unmarked": (["unmarked road"], ["signs", "pedestrians", "low light"]),
}


def _score(found: set[str], required: list[str], nice: list[str]) -> int:
    penalty = 1000 if "vehicle too close" in found else 0
    return 100 * len(found & set(required)) + 10 * len(found & set(nice)) + len(found) - penalty


def choose_segments(seed: int, frames_per_segment: int, fps: float, log: Callable[[str], None] = print,
                    candidates: int = CANDIDATES_PER_SEGMENT) -> list[Segment]:
    """For each segment, the first drive seed from `seed` on that shows all it wants (or the best)."""

    preview = CameraModel().scaled(320, 180)
    samples = np.linspace(0, frames_per_segment - 1, PREVIEW_SAMPLES).astype(int)
    segments = []
    for index, (name, (required, nice)) in enumerate(SEGMENT_WANTS.items()):
        best: tuple[int, int, set[str]] = (-1, seed, set())
        for k in range(candidates):
            candidate = seed + 1000 * index + k  # disjoint seed ranges per segment
            drive = Drive(candidate, camera=preview, fps=fps)
            found = _features([drive.frame(int(i)) for i in samples])
            score = _score(found, required, nice)
            if score > best[0]:
                best = (score, candidate, found)
            if set(required + nice) <= found and "vehicle too close" not in found:
                break
        _, chosen, found = best
        missing = [w for w in required + nice if w not in found]
        segments.append(Segment(name, chosen, index * frames_per_segment, frames_per_segment, sorted(found), missing))
        log(f"segment {name}: drive seed {chosen} shows {', '.join(sorted(found)) or 'nothing special'}"
            + (f"; missing {', '.join(missing)}" if missing else ""))
    return segments


# -- ground truth ---------------------------------------------------------------------------
def _r(values: Any) -> Any:
    return np.round(np.asarray(values, np.float64), 1).tolist()


def mask_polygons(mask: np.ndarray, min_area_px: float = 50.0, epsilon_px: float = 2.0) -> list[list[list[float]]]:
    """Outlines of a binary mask, largest first, simplified to `epsilon_px` (compact GT, not full masks).

    Holes are not kept: fill the polygons to get the mask back (what the IoU metrics need).
    """
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    contours = sorted((c for c in contours if cv2.contourArea(c) >= min_area_px), key=cv2.contourArea, reverse=True)
    return [_r(cv2.approxPolyDP(c, epsilon_px, True).reshape(-1, 2)) for c in contours]


def frame_ground_truth(frame: Any, index: int, stamp_ns: int, segment: str) -> dict[str, Any]:
    return {
        "index": index, "stamp_ns": stamp_ns, "segment": segment,
        "time_of_day": frame.meta.get("time_of_day"), "unmarked": bool(frame.meta.get("unmarked")),
        "n_lanes": frame.meta.get("n_lanes"),
        "objects": [{"track_id": int(o.track_id), "label": o.label, "kind": o.kind, "category": int(o.category),
                     "box": _r(o.box), "distance_m": round(float(o.distance_m), 2),
                     "light_state": int(o.light_state), "sign_type": int(o.sign_type),
                     "occlusion": round(float(o.occlusion), 2), "truncation": round(float(o.truncation), 2)}
                    for o in frame.objects],
        "lanes": [{"position": int(lane.position), "marking": lane.marking, "points_px": _r(lane.points_px)}
                  for lane in frame.lanes],
        "ego_lane_polygon": _r(frame.ego_lane_polygon),
        "road_polygons": mask_polygons(frame.class_ids == ROAD),
        "sidewalk_polygons": mask_polygons(frame.class_ids == SIDEWALK),
    }


def load_ground_truth(path: str | Path) -> dict[str, Any]:
    """<bag>_gt.json -> dict; `frames` indexed by position, `by_stamp` maps stamp_ns -> frame."""
    data = json.loads(Path(path).read_text())
    if data.get("format") != GT_FORMAT:
        raise ValueError(f"{path} is not a roadsense demo ground truth file (format {data.get('format')!r})")
    data["by_stamp"] = {f["stamp_ns"]: f for f in data["frames"]}
    return data


def ground_truth_path(bag: str | Path) -> Path:
    bag = Path(bag)
    return bag.with_name(bag.name + "_gt.json")


# -- writing ---------------------------------------------------------------------------------
def write_demo_bag(out: str | Path, seconds: float, seed: int, fps: float = 10.0, quality: int = 75,
                   overwrite: bool = False, log: Callable[[str], None] = print, camera: Any = None,
                   candidates: int = CANDIDATES_PER_SEGMENT) -> dict[str, Any]:
    """Render the demo drive into the MCAP bag `out` and its ground truth; return a summary."""

    out = Path(out)
    gt_path = ground_truth_path(out)
    if overwrite and out.exists():
        shutil.rmtree(out)
    n_segments = len(SEGMENT_WANTS)
    per_segment = max(1, int(round(seconds * fps / n_segments)))
    segments = choose_segments(seed, per_segment, fps, log, candidates)
    camera = camera or CameraModel()
    intrinsics = Intrinsics.from_values(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    types = typestore().types
    gt_frames: list[dict[str, Any]] = []
    jpeg_bytes = 0
    with BagWriter(out, storage="mcap") as writer:
        writer.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage")
        writer.add_topic(INFO_TOPIC, "sensor_msgs/msg/CameraInfo")
        for segment in segments:
            for local, frame in enumerate(Drive(segment.drive_seed, camera=camera, fps=fps).frames(segment.frames)):
                index = segment.first_frame + local
                stamp_ns = START_NS + int(round(index * 1e9 / fps))
                ok, jpeg = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
                if not ok:
                    raise ValueError(f"frame {index}: JPEG encoding failed")
                jpeg_bytes += len(jpeg)
                header = header_message(stamp_ns)
                writer.write(IMAGE_TOPIC, stamp_ns, types["sensor_msgs/msg/CompressedImage"](
                    header=header, format="jpeg", data=jpeg.reshape(-1)))
                writer.write(INFO_TOPIC, stamp_ns, camera_info_message(intrinsics, header))
                gt_frames.append(frame_ground_truth(frame, index, stamp_ns, segment.name))
                if (index + 1) % 20 == 0:
                    log(f"  {index + 1}/{per_segment * n_segments} frames, {jpeg_bytes / 1e6:.1f} MB of JPEG")
    ground_truth = {
        "format": GT_FORMAT, "bag": out.name, "topic": IMAGE_TOPIC, "fps": fps, "seed": seed,
        "jpeg_quality": quality, "camera": asdict(camera), "segments": [asdict(s) for s in segments],
        "frames": gt_frames,
    }
    gt_path.write_text(json.dumps(ground_truth, separators=(",", ":")) + "\n")
    bag_bytes = sum(p.stat().st_size for p in out.iterdir())
    return {"bag": str(out), "ground_truth": str(gt_path), "frames": len(gt_frames),
            "seconds": len(gt_frames) / fps, "bag_mb": bag_bytes / 1e6, "gt_mb": gt_path.stat().st_size / 1e6,
            "segments": [asdict(s) for s in segments]}
