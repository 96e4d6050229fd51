"""Ego-vehicle mask: the car's own hood / dashboard in the frame, so that no node reports it (no rclpy).

Spec (the nodes' ego_mask parameter, the CLI's --ego-mask, the ego_mask: key of a calibration file):

    "" | "none"                       off
    "band:F"                          the bottom fraction F of the image, 0 < F < 1
    "polygon:x1,y1,x2,y2,x3,y3,..."   a polygon in fractions of the image width / height (>= 3 points, each in [0, 1])
    "calibration:PATH"                the ego_mask: key (band or polygon) of the ROS camera_info YAML file PATH
    "calibration"                     the same, from the calibration_file argument of parse_ego_mask
    "auto"                            estimated from the first frames (EgoMaskEstimator; EgoMaskSource in the nodes)

Fractions make a mask resolution-independent: a pixel is on the ego vehicle when its centre lies in the polygon.

Box rule (EgoMask.box_on_ego): a box is the ego vehicle's when at least min_overlap of its area lies in the mask, or
when its bottom-centre pixel lies in the mask's lower half (at or below the middle of the mask's rows in that
column). An object ahead is hidden by the hood below the hood's edge, so its box ends at that edge (give or take
its fit) and is kept; a box of the hood itself reaches down into the hood, to the image bottom.

Estimator (EgoMaskEstimator), deterministic: `frames` frames, downscaled to 160 px wide grey. A pixel moves when
its temporal std reaches MOVING_LEVEL; too few moving pixels: no mask ("does not move enough", retried by
EgoMaskSource). Still pixels (std under a level relative to the scene's motion) connected to the bottom border, in
the bottom MAX_HEIGHT of the image, are the candidate. Flat asphalt is as still as a hood, so the candidate is cut
at the hood's outline: a near-horizontal edge of the mean image that every frame shares, followed across the
columns as one path (_outline, a small dynamic programme: lane lines are steeper, moving edges are blurred in the
mean). The per-column top of that path, median-smoothed and simplified, is the "polygon:..." mask. No mask, with
the reason, when no still region touches the bottom, or its steady outline is missing, narrower than MIN_WIDTH or
smaller than MIN_AREA.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

OFF = ("", "none")
AUTO = "auto"
SPEC_FORMS = "'', 'none', 'band:F', 'polygon:x1,y1,x2,y2,x3,y3,...', 'calibration[:PATH]' or 'auto'"
CALIBRATION_KEY = "ego_mask"

# estimator constants (grey levels of the 160-px image; shares of its pixels / columns / rows)
WORK_WIDTH = 160
DEFAULT_FRAMES = 30      # frames an estimate is made from (the nodes: their ego_mask_frames)
MOVING_LEVEL = 6.0       # temporal std of a moving pixel
MIN_MOVING_SHARE = 0.10  # share of moving pixels for a scene that moves
STILL_LEVEL = 2.0        # temporal std of a still pixel, at least ...
STILL_SHARE = 0.15       # ... or this share of the 90th percentile of the frame's (a hood's reflections move a bit)
MAX_HEIGHT = 0.45        # the hood lies in the bottom 45% of the image
EDGE_LEVEL = 3.0         # |d/dy| of the mean image at a hood's outline [grey levels / px]
EDGE_RATIO = 2.5         # ... at least this times |d/dx| (near horizontal; lane lines are steeper)
STEADY = 0.7             # ... and this share of the frames' own |d/dy| (the same edge in every frame)
OUTLINE_JUMP = 1.0       # cost per row the outline moves between columns (reward: 1 per column on an edge)
OUTLINE_HIGHER = 0.01    # reward per row of height (of two parallel edges, the upper one: the outline)
OUTLINE_GAP = 3.0        # cost of starting / ending the outline (columns without hood)
OUTLINE_BRIDGE = 0.5     # cost per column the outline crosses without an edge
SMOOTH_COLUMNS = 9       # median over columns of the outline's top
SIMPLIFY_PX = 0.5        # the polygon leaves the top profile by at most this [px of the 160-px image]
MIN_WIDTH = 0.25         # share of the image width along which an edge supports the outline
MIN_AREA = 0.005         # share of the image


@dataclass(frozen=True)
class EgoMask:
    """The ego vehicle's region: a polygon in fractions (x of the width, y of the height); spec: its spec string."""

    polygon: tuple[tuple[float, float], ...]
    spec: str = ""

    def __post_init__(self) -> None:
        _check_polygon(self.polygon, self.spec or "EgoMask")
        if not self.spec:
            object.__setattr__(self, "spec", polygon_spec(self.polygon))

    @classmethod
    def band(cls, fraction: float) -> "EgoMask":
        """The bottom `fraction` of the image."""
        if not (math.isfinite(fraction) and 0.0 < fraction < 1.0):
            raise ValueError(f"ego mask band fraction {fraction} must be in (0, 1)")
        top = 1.0 - fraction
        return cls(((0.0, top), (1.0, top), (1.0, 1.0), (0.0, 1.0)), f"band:{fraction:g}")

    def mask(self, width: int, height: int) -> np.ndarray:
        """H x W bool, True on the ego vehicle (cached per size; read-only)."""
        return _tables(self.polygon, int(width), int(height))[0]

    def pixel_polygon(self, width: int, height: int) -> np.ndarray:
        """The polygon in pixels (N, 2) float32, for drawing."""
        return (np.asarray(self.polygon, np.float64) * [width, height]).astype(np.float32)

    def box_on_ego(self, x1: float, y1: float, x2: float, y2: float, width: int, height: int,
                   min_overlap: float = 0.5) -> bool:
        """The box rule of the module docstring for one xyxy box [px]."""
        return not bool(self.keep_off_ego(np.array([[x1, y1, x2, y2]]), width, height, min_overlap)[0])

    def keep_off_ego(self, boxes_xyxy: np.ndarray, width: int, height: int, min_overlap: float = 0.5) -> np.ndarray:
        """(N,) bool: True for the boxes (N, 4 xyxy px) that are not on the ego vehicle."""
        boxes = np.asarray(boxes_xyxy, np.float64).reshape(-1, 4)
        if not len(boxes):
            return np.zeros(0, bool)
        mask, integral, middle = _tables(self.polygon, int(width), int(height))
        h, w = mask.shape
        xa, xb = (np.clip(np.round(boxes[:, i]), 0, w).astype(np.int64) for i in (0, 2))
        ya, yb = (np.clip(np.round(boxes[:, i]), 0, h).astype(np.int64) for i in (1, 3))
        xa, xb = np.minimum(xa, xb), np.maximum(xa, xb)
        ya, yb = np.minimum(ya, yb), np.maximum(ya, yb)
        inside = integral[yb, xb] - integral[ya, xb] - integral[yb, xa] + integral[ya, xa]
        area = (xb - xa) * (yb - ya)
        overlap = np.where(area > 0, inside / np.maximum(area, 1), 0.0)
        col = np.clip(np.floor((boxes[:, 0] + boxes[:, 2]) / 2.0), 0, w - 1).astype(np.int64)
        row = np.clip(np.ceil(np.maximum(boxes[:, 1], boxes[:, 3])) - 1, 0, h - 1).astype(np.int64)
        deep = mask[row, col] & (row >= middle[col])
        return ~((overlap >= min_overlap) | deep)

    def points_off_ego(self, points_xy: np.ndarray, width: int, height: int) -> np.ndarray:
        """(N,) bool: True for the points (N, 2 x,y px) not on the ego vehicle (points off the image are kept)."""
        pts = np.asarray(points_xy, np.float64).reshape(-1, 2)
        mask = self.mask(width, height)
        h, w = mask.shape
        xi, yi = np.floor(pts[:, 0]).astype(np.int64), np.floor(pts[:, 1]).astype(np.int64)
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        keep = np.ones(len(pts), bool)
        keep[ok] = ~mask[yi[ok], xi[ok]]
        return keep


def polygon_spec(polygon: tuple[tuple[float, float], ...] | np.ndarray) -> str:
    """The "polygon:..." spec of fractions (3 decimals), to log or to paste as a parameter."""
    return "polygon:" + ",".join(f"{v:.3f}".rstrip("0").rstrip(".") or "0" for pt in polygon for v in pt)


def is_auto(spec: str) -> bool:
    return spec.strip().lower() == AUTO


def parse_ego_mask(spec: str, calibration_file: str | Path | None = None) -> EgoMask | None:
    """The EgoMask of a fixed spec (module docstring); None when off. 'auto' is estimated, not parsed (EgoMaskSource).

    Bad specs raise ValueError naming the part that is wrong; a missing calibration file FileNotFoundError.
    """
    if not isinstance(spec, str):
        raise ValueError(f"ego mask spec must be a string, got {type(spec).__name__} {spec!r}")
    text = spec.strip()
    kind, _, rest = text.partition(":")
    kind = kind.strip().lower()
    if text.lower() in OFF:
        return None
    if kind == AUTO:
        raise ValueError(f"ego mask spec '{spec}': 'auto' is estimated from frames (EgoMaskSource / "
                         "EgoMaskEstimator), it has no fixed mask")
    if kind == "band":
        try:
            fraction = float(rest)
        except ValueError:
            raise ValueError(f"ego mask spec '{spec}': band fraction '{rest.strip()}' is not a number "
                             "(expected band:F, 0 < F < 1)") from None
        try:
            return EgoMask.band(fraction)
        except ValueError:
            raise ValueError(f"ego mask spec '{spec}': band fraction {rest.strip()} must be in (0, 1)") from None
    if kind == "polygon":
        return EgoMask(_parse_polygon(rest, spec), text)
    if kind == "calibration":
        return _from_calibration(rest.strip() or calibration_file, spec)
    raise ValueError(f"ego mask spec '{spec}': unknown form '{kind}'; expected {SPEC_FORMS}")


def _parse_polygon(text: str, spec: str) -> tuple[tuple[float, float], ...]:
    parts = [p.strip() for p in text.split(",")]
    values = []
    for k, part in enumerate(parts, 1):
        try:
            values.append(float(part))
        except ValueError:
            raise ValueError(f"ego mask spec '{spec}': polygon value {k} '{part}' is not a number") from None
    if len(values) % 2:
        raise ValueError(f"ego mask spec '{spec}': polygon needs x,y pairs, got {len(values)} numbers")
    if len(values) < 6:
        raise ValueError(f"ego mask spec '{spec}': polygon needs at least 3 points (6 numbers), "
                         f"got {len(values) // 2}")
    polygon = tuple(zip(values[0::2], values[1::2]))
    _check_polygon(polygon, spec)
    return polygon


def _check_polygon(polygon: tuple[tuple[float, float], ...], spec: str) -> None:
    if len(polygon) < 3:
        raise ValueError(f"ego mask '{spec}': a polygon needs at least 3 points, got {len(polygon)}")
    for k, (x, y) in enumerate(polygon, 1):
        for name, v in (("x", x), ("y", y)):
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"ego mask '{spec}': polygon point {k} ({x:g}, {y:g}): {name} must be in [0, 1] "
                                 "(fractions of the image width / height)")
    pts = np.asarray(polygon, np.float64)
    area = 0.5 * abs(np.dot(pts[:, 0], np.roll(pts[:, 1], -1)) - np.dot(pts[:, 1], np.roll(pts[:, 0], -1)))
    if area <= 0.0:
        raise ValueError(f"ego mask '{spec}': the polygon has zero area")


def _from_calibration(path: str | Path | None, spec: str) -> EgoMask | None:
    from perception_nodes.core.frame_sources import read_calibration_yaml

    if not path:
        raise ValueError(f"ego mask spec '{spec}': 'calibration' needs the camera's calibration file: give "
                         "'calibration:PATH' (a ROS camera_info YAML with an ego_mask: key)")
    data = read_calibration_yaml(path)
    if CALIBRATION_KEY not in data:
        raise ValueError(f"calibration file {path} has no '{CALIBRATION_KEY}' key (expected e.g. "
                         f"'{CALIBRATION_KEY}: band:0.1' or '{CALIBRATION_KEY}: polygon:...')")
    value = data[CALIBRATION_KEY]
    value = "" if value is None else value
    kind = value.strip().partition(":")[0].lower() if isinstance(value, str) else ""
    if not isinstance(value, str) or (value.strip().lower() not in OFF and kind not in ("band", "polygon")):
        raise ValueError(f"calibration file {path}: {CALIBRATION_KEY} {value!r} must be 'band:F', "
                         "'polygon:x1,y1,...' or ''")
    try:
        return parse_ego_mask(value)
    except ValueError as error:
        raise ValueError(f"calibration file {path}: {error}") from None


@functools.lru_cache(maxsize=16)
def _tables(polygon: tuple[tuple[float, float], ...], width: int, height: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mask (H x W bool, pixel centres inside, even-odd rule), its integral image ((H+1) x (W+1)) and, per
    column, the middle row of the mask (H where the column has none)."""
    if width < 1 or height < 1:
        raise ValueError(f"image size {width}x{height} must be positive")
    pts = np.asarray(polygon, np.float64)
    x0, y0 = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    yc = (np.arange(height) + 0.5) / height
    xc = (np.arange(width) + 0.5) / width
    mask = np.zeros((height, width), bool)
    for r, y in enumerate(yc):
        crossing = ((y0 <= y) & (y < y1)) | ((y1 <= y) & (y < y0))
        if not crossing.any():
            continue
        a, b, c, d = x0[crossing], y0[crossing], x1[crossing], y1[crossing]
        xs = np.sort(a + (y - b) * (c - a) / (d - b))
        mask[r] = np.searchsorted(xs, xc, side="right") % 2 == 1
    integral = np.zeros((height + 1, width + 1), np.int64)
    integral[1:, 1:] = mask.cumsum(0).cumsum(1)
    rows = np.arange(height)[:, None]
    top = np.where(mask.any(0), np.where(mask, rows, height).min(0), height)
    bottom = np.where(mask.any(0), np.where(mask, rows, -1).max(0), height)
    middle = (top + bottom) / 2.0
    for array in (mask, integral, middle):
        array.setflags(write=False)
    return mask, integral, middle


@dataclass(frozen=True)
class EgoMaskEstimate:
    """The estimator's result: mask None (no ego vehicle found) with the reason, or the mask and a summary."""

    mask: EgoMask | None
    reason: str
    retry: bool = False   # no mask only because the scene did not move: a later window may find one


MIN_FRAME_SIDE = 16  # px; smaller frames are skipped by the estimator


class EgoMaskEstimator:
    """Estimate the ego mask from a frame sequence (module docstring). Deterministic for the same frames."""

    def __init__(self, frames: int = DEFAULT_FRAMES, work_width: int = WORK_WIDTH) -> None:
        if frames < 2:
            raise ValueError(f"the ego mask estimator needs at least 2 frames, got {frames}")
        self.frames = int(frames)
        self.work_width = int(work_width)
        self._stack: list[np.ndarray] = []
        self.result: EgoMaskEstimate | None = None

    def add(self, image: np.ndarray) -> EgoMaskEstimate | None:
        """Feed one grey or BGR frame; None while collecting, then the estimate (also kept in .result)."""
        if self.result is not None:
            return self.result
        if min(np.asarray(image).shape[:2]) < MIN_FRAME_SIDE:
            return None  # too small to show a hood: not counted (the node reports such a frame itself)
        small = _small_grey(image, self.work_width)
        if self._stack and small.shape != self._stack[0].shape:
            self._stack = []  # the image size changed: start again
        self._stack.append(small)
        if len(self._stack) < self.frames:
            return None
        self.result = estimate_from_stack(np.stack(self._stack))
        self._stack = []
        return self.result


def _small_grey(image: np.ndarray, work_width: int) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or min(img.shape) < 2:
        raise ValueError(f"ego mask estimator: expected a grey or BGR image, got shape {np.asarray(image).shape}")
    h, w = img.shape
    size = (min(work_width, w), max(2, round(h * min(work_width, w) / w)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA).astype(np.float32)


def estimate_from_stack(stack: np.ndarray) -> EgoMaskEstimate:
    """The ego mask of a (T, h, w) grey stack (already downscaled; the estimator's second half)."""
    stack = np.asarray(stack, np.float32)
    _, h, w = stack.shape
    spread = cv2.blur(stack.std(0), (3, 3))
    share = float((spread >= MOVING_LEVEL).mean())
    if share < MIN_MOVING_SHARE:
        return EgoMaskEstimate(None, f"the scene does not move enough ({100 * share:.0f}% of the image changed, "
                                     f"need {100 * MIN_MOVING_SHARE:.0f}%): parked or a static view", retry=True)
    band = int(math.ceil(MAX_HEIGHT * h))
    still_level = max(STILL_LEVEL, STILL_SHARE * float(np.percentile(spread, 90)))
    still = (spread <= still_level).astype(np.uint8)
    still[: h - band] = 0
    _, labels = cv2.connectedComponents(still, connectivity=4)
    region = np.isin(labels, np.unique(labels[-1][labels[-1] > 0]))
    run = np.argmin(np.vstack([region[::-1], np.zeros((1, w), bool)]), axis=0)  # still rows from the bottom up
    if not run.any():
        return EgoMaskEstimate(None, "no still region touches the bottom border")
    edge, strength = _stable_edges(stack, band)
    for x in range(w):  # only the edges the still run from the bottom reaches
        edge[: max(h - run[x] - 3, h - band), x] = False
    top, supported = _outline(edge, strength, band)
    top = _median(top, SMOOTH_COLUMNS)  # notches of a few columns (a missed or an inner edge) are noise
    present = top < h - 0.5
    if not supported.any():
        return EgoMaskEstimate(None, "the still region at the bottom border has no steady edge (a flat road, "
                                     "not a hood)")
    width_share = float(supported.mean())
    if width_share < MIN_WIDTH:
        return EgoMaskEstimate(None, f"the still bottom region's steady edge spans {100 * width_share:.0f}% of "
                                     f"the image width (need {100 * MIN_WIDTH:.0f}%)")
    area = float((h - top).sum()) / (h * w)
    if area < MIN_AREA:
        return EgoMaskEstimate(None, f"the still bottom region is {100 * area:.1f}% of the image "
                                     f"(need {100 * MIN_AREA:.1f}%)")
    mask = EgoMask(_profile_polygon(top, h, w))
    return EgoMaskEstimate(mask, f"{100 * area:.1f}% of the image, {100 * float(present.mean()):.0f}% of the "
                                 "bottom border")


def _stable_edges(stack: np.ndarray, band: int) -> tuple[np.ndarray, np.ndarray]:
    """Near-horizontal edges of the mean image that every frame shares (a still outline, not a moving or a
    blurred one) in the bottom `band` rows: (bool map, |d/dy| of the mean image)."""
    def sobel(image: np.ndarray, dx: int, dy: int) -> np.ndarray:
        return cv2.Sobel(cv2.GaussianBlur(image, (3, 3), 0), cv2.CV_32F, dx, dy, ksize=3) / 8.0

    mean = stack.mean(0)
    gy, gx = np.abs(sobel(mean, 0, 1)), np.abs(sobel(mean, 1, 0))
    per_frame = np.mean([np.abs(sobel(frame, 0, 1)) for frame in stack], axis=0)
    edge = (gy >= EDGE_LEVEL) & (gy >= EDGE_RATIO * gx) & (gy >= STEADY * per_frame)
    edge[: stack.shape[1] - band] = False
    return edge, gy


def _outline(edge: np.ndarray, strength: np.ndarray, band: int) -> tuple[np.ndarray, np.ndarray]:
    """The hood's top outline: one path across the columns through the edge rows (reward 1 per column on an
    edge, a little more the higher it is; OUTLINE_BRIDGE per column off an edge), paying OUTLINE_JUMP per row it
    moves up or down and OUTLINE_GAP to start or end (columns without hood). Returns per column the top
    (pixel-edge row, sub-pixel on an edge; h = no hood) and whether an edge supports it. Ties: the first state."""
    h, w = edge.shape
    rows = np.arange(h - band, h)
    n = len(rows)  # states 0..n-1: the top at rows[i]; state n: no hood in this column
    reward = np.zeros((w, n + 1))
    reward[:, :n] = np.where(edge[rows].T, 1.0 + OUTLINE_HIGHER * (h - rows), -OUTLINE_BRIDGE)
    step = np.full((n + 1, n + 1), OUTLINE_GAP)
    step[:n, :n] = OUTLINE_JUMP * np.abs(rows[:, None] - rows[None, :])
    step[n, n] = 0.0
    score = reward[0] - step[n]  # from "no hood" before the first column
    back = np.zeros((w, n + 1), np.int64)
    for x in range(1, w):
        total = score[:, None] - step  # [from, to]
        back[x] = np.argmax(total, axis=0)
        score = total[back[x], np.arange(n + 1)] + reward[x]
    state = int(np.argmax(score - step[:, n]))  # and back to "no hood" after the last column
    path = np.zeros(w, np.int64)
    for x in range(w - 1, -1, -1):
        path[x] = state
        state = back[x, state]
    top = np.full(w, float(h))
    supported = np.zeros(w, bool)
    for x, i in enumerate(path):
        if i == n:
            continue
        top[x] = float(rows[i])
        if edge[rows[i], x]:  # the edge's |d/dy|-weighted centre row, + 0.5 to the pixel edge
            lo, hi = rows[i], rows[i] + 1
            while lo > 0 and edge[lo - 1, x]:
                lo -= 1
            while hi < h and edge[hi, x]:
                hi += 1
            top[x] = float(np.average(np.arange(lo, hi), weights=strength[lo:hi, x])) + 0.5
            supported[x] = True
    return top, supported


def _median(values: np.ndarray, window: int) -> np.ndarray:
    padded = np.pad(np.asarray(values, np.float64), window // 2, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(padded, window), axis=1)


def _profile_polygon(top: np.ndarray, h: int, w: int) -> tuple[tuple[float, float], ...]:
    """Per-column top rows (pixel-edge rows; h = none) -> a simplified polygon in fractions, closed along the
    bottom border."""
    xs = np.concatenate([[0.0], np.arange(w) + 0.5, [float(w)]])
    ys = np.concatenate([[top[0]], top, [top[-1]]]).astype(np.float64)
    line = np.stack([xs, ys], 1).astype(np.float32).reshape(-1, 1, 2)
    simple = cv2.approxPolyDP(line, SIMPLIFY_PX, False).reshape(-1, 2).astype(np.float64)
    pts = np.concatenate([simple, [[w, h], [0.0, h]]]) / [w, h]
    pts = np.round(np.clip(pts, 0.0, 1.0), 3)
    keep = [0] + [i for i in range(1, len(pts)) if not np.array_equal(pts[i], pts[i - 1])]
    return tuple((float(x), float(y)) for x, y in pts[keep])


class EgoMaskSource:
    """The mask a node applies: fixed from its spec, or with 'auto' estimated from the node's first frames.

    update(image) feeds the estimator while it runs and returns a line to log (each event once), else None;
    .mask is the current mask (None: off, or not estimated yet). A window in which the scene did not move is
    followed by another; any other estimate is final.
    """

    def __init__(self, spec: str, frames: int = DEFAULT_FRAMES, calibration_file: str | Path | None = None) -> None:
        self.spec = spec
        self.estimator = EgoMaskEstimator(frames) if is_auto(spec) else None
        self.mask = None if self.estimator is not None else parse_ego_mask(spec, calibration_file)
        self._told: set[str] = set()

    @property
    def estimating(self) -> bool:
        return self.estimator is not None

    def describe(self) -> str:
        if self.estimator is not None:
            return f"ego mask auto (estimated from {self.estimator.frames} frames)"
        return f"ego mask {self.mask.spec}" if self.mask is not None else "ego mask off"

    def update(self, image: np.ndarray) -> str | None:
        if self.estimator is None:
            return None
        frames = self.estimator.frames
        result = self.estimator.add(image)
        if result is None:
            return self._once("start", f"ego mask: estimating from the first {frames} frames (no mask until then)")
        if result.retry:
            self.estimator = EgoMaskEstimator(frames, self.estimator.work_width)
            return self._once("retry", f"ego mask: none yet, {result.reason}; estimating again on the next frames")
        self.estimator = None
        self.mask = result.mask
        if result.mask is None:
            return f"ego mask: none found ({result.reason})"
        return f"ego mask estimated ({result.reason}): {result.mask.spec}  (set ego_mask to this to fix it)"

    def _once(self, key: str, line: str) -> str | None:
        if key in self._told:
            return None
        self._told.add(key)
        return line
