"""Track ids across frames, per-track distance smoothing, range rate and time to collision.

Association is greedy per category: IoU first, then box-centre distance (normalised by the box size)
for objects that moved too far for any overlap. Each track carries an alpha-beta filter on distance,
which gives the smoothed distance and the range rate; TTC = distance / closing speed.
Time comes from the source stamps, so a replayed bag behaves like a live camera.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

Box = tuple[float, float, float, float]


@dataclass(frozen=True)
class TrackerConfig:
    iou_threshold: float = 0.3        # minimum IoU to continue a track
    centre_threshold: float = 0.5     # else: max centre distance / mean box diagonal
    max_age_s: float = 1.0            # a track unseen for longer is dropped
    alpha: float = 0.35               # alpha-beta filter gains (distance, rate): near critical damping
    beta: float = 0.07
    min_closing_mps: float = 0.3      # slower closing counts as "not closing" (TTC = +inf)
    max_coast_s: float = 0.5          # report a predicted distance this long after the last measurement
    min_rate_updates: int = 3         # the rate (and TTC) is reported after this many measurements


@dataclass
class DistanceFilter:
    """Alpha-beta filter on distance [m] and its rate [m/s]."""

    distance: float = float("nan")
    rate: float = float("nan")
    last_t: float = float("nan")
    updates: int = 0

    def update(self, z: float, t: float, alpha: float, beta: float) -> None:
        if not math.isfinite(z):
            return
        if self.updates == 0:
            # the rate starts at 0, not at a two-frame difference: that one is pure noise at 10 Hz
            self.distance, self.rate, self.last_t, self.updates = z, 0.0, t, 1
            return
        dt = t - self.last_t
        if dt <= 0:  # duplicate or out-of-order stamp: no information about the rate
            return
        predicted = self.distance + self.rate * dt
        residual = z - predicted
        self.distance = predicted + alpha * residual
        self.rate = self.rate + beta * residual / dt
        self.last_t = t
        self.updates += 1

    def predict(self, t: float, max_coast_s: float) -> float:
        """Distance at time t; NaN without a measurement within max_coast_s."""
        if self.updates == 0 or not t - self.last_t <= max_coast_s:
            return float("nan")
        return self.distance + self.rate * max(0.0, t - self.last_t)


@dataclass
class Track:
    track_id: int
    category: int
    box: Box
    last_seen: float
    filter: DistanceFilter = field(default_factory=DistanceFilter)


@dataclass(frozen=True)
class TrackOutput:
    track_id: int
    smoothed_distance_m: float
    range_rate_mps: float
    ttc_s: float


def iou(a: Box, b: Box) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def centre_distance(a: Box, b: Box) -> float:
    """Distance between box centres over the mean box diagonal (scale-free)."""
    ca = ((a[0] + a[2]) / 2, (a[1] + a[3]) / 2)
    cb = ((b[0] + b[2]) / 2, (b[1] + b[3]) / 2)
    diag = (math.hypot(a[2] - a[0], a[3] - a[1]) + math.hypot(b[2] - b[0], b[3] - b[1])) / 2
    return math.hypot(ca[0] - cb[0], ca[1] - cb[1]) / max(diag, 1e-6)


def time_to_collision(distance: float, rate: float, min_closing_mps: float) -> float:
    """distance / closing speed; +inf when not closing; NaN when distance or rate is unknown."""
    if not (math.isfinite(distance) and math.isfinite(rate)):
        return float("nan")
    if rate > -min_closing_mps:
        return float("inf")
    return max(0.0, distance) / -rate


def greedy_match(tracks: Sequence[Track], boxes: Sequence[Box], config: TrackerConfig) -> dict[int, int]:
    """detection index -> track index, best pairs first: IoU pairs, then centre-distance pairs."""
    if not tracks or not boxes:
        return {}
    ious = np.array([[iou(t.box, b) for t in tracks] for b in boxes])
    centres = np.array([[centre_distance(t.box, b) for t in tracks] for b in boxes])
    # one score: any IoU pair beats any centre pair; within each, higher IoU / closer centre first
    score = np.where(ious >= config.iou_threshold, 1.0 + ious,
                     np.where(centres <= config.centre_threshold, 1.0 - centres, -1.0))
    matches: dict[int, int] = {}
    used_tracks: set[int] = set()
    for flat in np.argsort(-score, axis=None):
        d, t = np.unravel_index(flat, score.shape)
        if score[d, t] < 0:
            break
        if d in matches or t in used_tracks:
            continue
        matches[int(d)] = int(t)
        used_tracks.add(int(t))
    return matches


class Tracker:
    """Multi-object tracker; call update() once per frame in stamp order."""

    def __init__(self, config: TrackerConfig = TrackerConfig()) -> None:
        self.config = config
        self.tracks: list[Track] = []
        self._next_id = 1
        self.last_t = float("-inf")

    def update(self, t: float, boxes: Sequence[Box], categories: Sequence[int],
               distances: Sequence[float]) -> list[TrackOutput]:
        """Associate this frame's detections (time t [s]) and return one TrackOutput per detection.

        A frame older than the last one (released late by the stamp matcher) is associated but
        neither moves tracks nor starts new ones, so it cannot corrupt the filters.
        """
        cfg = self.config
        in_order = t >= self.last_t
        if in_order:
            self.last_t = t
            self.tracks = [tr for tr in self.tracks if t - tr.last_seen <= cfg.max_age_s]
        track_of: dict[int, Track] = {}
        for category in set(categories):
            idx = [i for i, c in enumerate(categories) if c == category]
            pool = [tr for tr in self.tracks if tr.category == category]
            for d, k in greedy_match(pool, [boxes[i] for i in idx], cfg).items():
                track_of[idx[d]] = pool[k]
        outputs = []
        for i, box in enumerate(boxes):
            track = track_of.get(i)
            if track is None and in_order:
                track = Track(self._next_id, categories[i], tuple(box), t)
                self._next_id += 1
                self.tracks.append(track)
            if track is None:
                outputs.append(TrackOutput(0, float("nan"), float("nan"), float("nan")))
                continue
            if in_order:
                track.box, track.last_seen = tuple(box), t
                track.filter.update(float(distances[i]), t, cfg.alpha, cfg.beta)
            outputs.append(self._output(track, t))
        return outputs

    def _output(self, track: Track, t: float) -> TrackOutput:
        smoothed = track.filter.predict(t, self.config.max_coast_s)
        known = math.isfinite(smoothed) and track.filter.updates >= self.config.min_rate_updates
        rate = track.filter.rate if known else float("nan")
        return TrackOutput(track.track_id, smoothed, rate,
                           time_to_collision(smoothed, rate, self.config.min_closing_mps))
