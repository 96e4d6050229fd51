"""The paper's hierarchical distance of an object from a dense depth map, and a median baseline.

Each step is its own function so it can be tested on hand-made arrays:

  crop_depth(box scaled to the depth resolution) -> invalid_to_nan -> [mask_by_classes] -> [exclude_boxes]
  -> min_pool (3x3, NaN-aware, borders padded with NaN) -> gaussian_inliers (mean +- 2 sigma)
  -> grouped_average_pool (kernels 2, 3, 5; flattened and concatenated) -> NaN removal -> mean

Why these steps: the min-pool pulls each pixel towards the nearest surface (a vehicle's rear face is in
front of the background seen through and around it); the inlier test drops what is left of the
background and of holes; pooling at several scales weights large coherent regions over single pixels.
Every function returns NaN (never raises) when nothing valid is left, so callers see "invalid".
Beyond the paper (optional): exclude_boxes blanks the pixels of overlapping objects that stand in front
(occluders()), which the min-pool would otherwise pick up; quantile_distance reads the near tail of the
box's depths; ground_contact_distance reads the depth of the ground the object stands on, just below its
box, where a network's depth is smooth and reliable (vehicle pixels are where it bleeds the background).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from perception_nodes.classes import ROAD, SIDEWALK, VEHICLE_TRAIN_IDS

Box = tuple[float, float, float, float]  # x_min, y_min, x_max, y_max in source-image pixels


@dataclass(frozen=True)
class DistanceConfig:
    """Parameters of the hierarchical method (defaults: the paper's; mask off as in the original code)."""

    use_mask: bool = False
    mask_classes: tuple[int, ...] = VEHICLE_TRAIN_IDS
    min_pool_size: int = 3
    inlier_sigmas: float = 2.0
    pool_kernels: tuple[int, ...] = (2, 3, 5)
    min_valid_pixels: int = 1  # fewer valid depth pixels in the box -> invalid
    mask_fallback: bool = True  # mask leaves too few pixels (segmentation missed the object): measure unmasked
    quantile: float = 10.0      # percentile of the "quantile" method (beyond the paper)
    # "contact" method (beyond the paper): ground depth at the box's bottom edge
    ground_classes: tuple[int, ...] = (ROAD, SIDEWALK)
    contact_band: int = 6           # depth-map rows below the bottom edge fitted
    contact_min_visible: float = 0.3  # share of the bottom edge not hidden by objects in front
    contact_min_pixels: int = 4
    contact_near_m: float = 8.0     # nearer than this (by the in-box quantile): the box's own depths are better


def scale_box(box: Box, image_size: tuple[int, int], depth_shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Box in image pixels -> integer slice bounds (x0, y0, x1, y1) in a depth map of depth_shape (h, w).

    Bounds are widened outwards (floor / ceil) so a thin box keeps at least one depth pixel, then
    clipped to the map. None when the box is empty or lies outside the image.
    """
    image_w, image_h = image_size
    depth_h, depth_w = depth_shape
    x_min, y_min, x_max, y_max = (float(v) for v in box)
    if not all(math.isfinite(v) for v in (x_min, y_min, x_max, y_max)):
        return None
    if x_max <= x_min or y_max <= y_min or image_w <= 0 or image_h <= 0:
        return None
    sx, sy = depth_w / image_w, depth_h / image_h
    x0 = max(0, int(math.floor(x_min * sx)))
    y0 = max(0, int(math.floor(y_min * sy)))
    x1 = min(depth_w, int(math.ceil(x_max * sx)))
    y1 = min(depth_h, int(math.ceil(y_max * sy)))
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def crop_depth(depth: np.ndarray, bounds: tuple[int, int, int, int] | None) -> np.ndarray:
    """float32 copy of depth[y0:y1, x0:x1]; an empty (0, 0) array when bounds is None."""
    if bounds is None:
        return np.empty((0, 0), np.float32)
    x0, y0, x1, y1 = bounds
    return np.array(depth[y0:y1, x0:x1], dtype=np.float32, copy=True)


def mask_by_classes(crop: np.ndarray, class_crop: np.ndarray, classes: Iterable[int]) -> np.ndarray:
    """NaN wherever the segmentation class is not one of `classes` (e.g. the vehicle train ids)."""
    if crop.shape != class_crop.shape:
        raise ValueError(f"depth crop {crop.shape} and class crop {class_crop.shape} differ in shape")
    keep = np.isin(class_crop, np.asarray(tuple(classes)))
    return np.where(keep, crop, np.nan).astype(np.float32)


def invalid_to_nan(crop: np.ndarray) -> np.ndarray:
    """Zeros (the original's "no depth") -> NaN; also negatives and inf (sky in true depth maps)."""
    out = np.asarray(crop, dtype=np.float32).copy()
    out[~np.isfinite(out) | (out <= 0)] = np.nan
    return out


def min_pool(crop: np.ndarray, size: int = 3) -> np.ndarray:
    """NaN-aware size x size minimum filter, stride 1, same shape.

    Borders are padded with NaN, so a border pixel takes the minimum of its in-image neighbours only;
    a window with no valid pixel gives NaN.
    """
    if crop.size == 0 or size <= 1:
        return np.asarray(crop, np.float32).copy()
    pad = size // 2
    padded = np.pad(crop.astype(np.float32), ((pad, size - 1 - pad), (pad, size - 1 - pad)),
                    constant_values=np.nan)
    windows = np.lib.stride_tricks.sliding_window_view(padded, (size, size))
    # fmin-reduce ignores NaN unless the whole window is NaN
    return np.fmin.reduce(windows.reshape(*crop.shape, size * size), axis=-1)


def gaussian_inliers(values: np.ndarray, sigmas: float = 2.0) -> np.ndarray:
    """Keep values within mean +- sigmas * std of the valid values; others (and NaN) become NaN."""
    out = np.asarray(values, np.float32).copy()
    valid = np.isfinite(out)
    if not valid.any():
        return out
    mean = float(out[valid].mean())
    std = float(out[valid].std())
    out[~valid | (np.abs(out - mean) > sigmas * std)] = np.nan
    return out


def average_pool(crop: np.ndarray, kernel: int) -> np.ndarray:
    """NaN-aware average pooling, kernel x kernel, stride kernel (non-overlapping groups).

    Partial groups at the right / bottom edges are kept (ceil mode), so a crop smaller than the kernel
    still gives one value. A group without a valid pixel gives NaN.
    """
    if crop.size == 0:
        return np.empty((0, 0), np.float32)
    h, w = crop.shape
    out_h, out_w = -(-h // kernel), -(-w // kernel)
    padded = np.full((out_h * kernel, out_w * kernel), np.nan, np.float32)
    padded[:h, :w] = crop
    groups = padded.reshape(out_h, kernel, out_w, kernel).transpose(0, 2, 1, 3).reshape(out_h, out_w, -1)
    valid = np.isfinite(groups)
    counts = valid.sum(axis=-1)
    sums = np.where(valid, groups, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan).astype(np.float32)


def grouped_average_pool(crop: np.ndarray, kernels: Sequence[int] = (2, 3, 5)) -> np.ndarray:
    """Average-pool with each kernel, flatten each result and concatenate them into one vector."""
    parts = [average_pool(crop, k).ravel() for k in kernels]
    return np.concatenate(parts) if parts else np.empty(0, np.float32)


def nan_free_mean(values: np.ndarray) -> float:
    """Mean of the finite values; NaN when there are none."""
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else float("nan")


def occluders(box: Box, others: Iterable[Box], margin_px: float = 2.0) -> list[Box]:
    """Boxes that overlap `box` and reach lower in the image (nearer on a flat road): likely in front of it."""
    out = []
    for other in others:
        if other is box:
            continue
        overlap_x = min(box[2], other[2]) - max(box[0], other[0])
        overlap_y = min(box[3], other[3]) - max(box[1], other[1])
        if overlap_x > 0 and overlap_y > 0 and other[3] > box[3] + margin_px:
            out.append(other)
    return out


def exclude_boxes(crop: np.ndarray, bounds: tuple[int, int, int, int], boxes: Sequence[Box],
                  image_size: tuple[int, int], depth_shape: tuple[int, int]) -> np.ndarray:
    """NaN inside each of `boxes` (image px, scaled to the depth like the crop): drops an occluder's pixels."""
    out = crop.copy()
    x0, y0 = bounds[0], bounds[1]
    for other in boxes:
        b = scale_box(other, image_size, depth_shape)
        if b is not None:
            out[max(0, b[1] - y0):max(0, b[3] - y0), max(0, b[0] - x0):max(0, b[2] - x0)] = np.nan
    return out


@dataclass
class BoxDepth:
    """The depth pixels of one box, after crop, optional mask and invalid -> NaN."""

    crop: np.ndarray
    valid_pixels: int = field(init=False)

    def __post_init__(self) -> None:
        self.valid_pixels = int(np.isfinite(self.crop).sum())


def box_depth(depth: np.ndarray, box: Box, image_size: tuple[int, int],
              class_ids: np.ndarray | None = None, config: DistanceConfig = DistanceConfig(),
              exclude: Sequence[Box] = ()) -> BoxDepth:
    """Steps 1-3: crop by the box scaled to the depth resolution, invalid -> NaN, mask (if on).

    With mask_fallback, a mask that leaves fewer than min_valid_pixels is ignored: a detected object the
    segmentation missed still gets a (background-biased) distance instead of none. `exclude` (boxes of
    objects in front, see occluders()) blanks their pixels, unless that would leave too few.
    """
    bounds = scale_box(box, image_size, depth.shape[:2])
    crop = invalid_to_nan(crop_depth(depth, bounds))
    enough = max(1, config.min_valid_pixels)
    if config.use_mask and class_ids is not None and crop.size:
        if class_ids.shape[:2] != depth.shape[:2]:
            raise ValueError(f"class ids {class_ids.shape} and depth {depth.shape} differ in size")
        x0, y0, x1, y1 = bounds
        masked = BoxDepth(mask_by_classes(crop, class_ids[y0:y1, x0:x1], config.mask_classes))
        if masked.valid_pixels >= enough or not config.mask_fallback:
            crop = masked.crop
    if exclude and crop.size:
        kept = BoxDepth(exclude_boxes(crop, bounds, exclude, image_size, depth.shape[:2]))
        if kept.valid_pixels >= enough:
            return kept
    return BoxDepth(crop)


def hierarchical_from_crop(crop: np.ndarray, config: DistanceConfig = DistanceConfig()) -> float:
    """Steps 4-8 on a cleaned crop: min-pool, inliers, grouped pooling, NaN removal, global mean."""
    if crop.size == 0 or int(np.isfinite(crop).sum()) < max(1, config.min_valid_pixels):
        return float("nan")
    pooled = min_pool(crop, config.min_pool_size)
    inliers = gaussian_inliers(pooled, config.inlier_sigmas)
    return nan_free_mean(grouped_average_pool(inliers, config.pool_kernels))


def hierarchical_distance(depth: np.ndarray, box: Box, image_size: tuple[int, int],
                          class_ids: np.ndarray | None = None, config: DistanceConfig = DistanceConfig(),
                          exclude: Sequence[Box] = ()) -> float:
    """Distance [m] to the object in `box` (source-image px of an image of image_size = (w, h)).

    NaN when the box is empty / outside or holds fewer than config.min_valid_pixels valid depths.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return hierarchical_from_crop(box_depth(depth, box, image_size, class_ids, config, exclude).crop, config)


def _valid_depths(depth: np.ndarray, box: Box, image_size: tuple[int, int], class_ids: np.ndarray | None,
                  config: DistanceConfig, exclude: Sequence[Box]) -> np.ndarray | None:
    """The box's valid depths after box_depth(), flattened; None when fewer than min_valid_pixels."""
    crop = box_depth(depth, box, image_size, class_ids, config, exclude).crop
    finite = crop[np.isfinite(crop)]
    return finite if finite.size >= max(1, config.min_valid_pixels) else None


def median_distance(depth: np.ndarray, box: Box, image_size: tuple[int, int],
                    class_ids: np.ndarray | None = None, config: DistanceConfig = DistanceConfig(),
                    exclude: Sequence[Box] = ()) -> float:
    """Baseline: median of the valid depths in the box (same crop / mask / exclusion / invalid handling)."""
    finite = _valid_depths(depth, box, image_size, class_ids, config, exclude)
    return float(np.median(finite)) if finite is not None else float("nan")


def quantile_distance(depth: np.ndarray, box: Box, image_size: tuple[int, int],
                      class_ids: np.ndarray | None = None, config: DistanceConfig = DistanceConfig(),
                      exclude: Sequence[Box] = ()) -> float:
    """Beyond the paper: a low percentile (config.quantile) of the valid depths in the box.

    Why: a network's depth bleeds the background into a vehicle's pixels, so the box's depths are
    biased far; the near tail is where the vehicle's own surface is (see `perception eval distance`).
    """
    finite = _valid_depths(depth, box, image_size, class_ids, config, exclude)
    return float(np.percentile(finite, config.quantile)) if finite is not None else float("nan")


def _visible_columns(c0: int, c1: int, exclude: Sequence[Box], sx: float) -> np.ndarray:
    """Columns c0..c1-1 of the depth map whose contact line no object in front hides (1 px margin)."""
    visible = np.ones(c1 - c0, bool)
    for other in exclude:
        a = max(c0, int(math.floor(other[0] * sx)) - 1)
        b = min(c1, int(math.ceil(other[2] * sx)) + 1)
        if b > a:
            visible[a - c0:b - c0] = False
    return visible


def fit_inverse_depth_rows(rows: np.ndarray, depths: np.ndarray, iterations: int = 3,
                           keep: float = 0.8) -> tuple[float, float] | None:
    """(a, b) of 1 / depth = a * row + b, least squares, trimming the worst residuals each pass.

    Why this model: on a plane seen from a level camera, inverse depth is linear in the image row, so a
    fit over a few rows interpolates the depth at a sub-pixel row. None when the rows cannot define it.
    """
    if rows.size < 2 or np.unique(rows).size < 2:
        return None
    inv = 1.0 / depths
    design = np.stack([rows, np.ones_like(rows)], 1)
    used = np.ones(rows.size, bool)
    coef = np.zeros(2)
    for _ in range(iterations):
        if np.unique(rows[used]).size < 2:
            return None
        coef = np.linalg.lstsq(design[used], inv[used], rcond=None)[0]
        residual = np.abs(design @ coef - inv)
        used = residual <= np.quantile(residual[used], keep) + 1e-12
    return float(coef[0]), float(coef[1])


def contact_depth(depth: np.ndarray, box: Box, image_size: tuple[int, int], class_ids: np.ndarray | None,
                  config: DistanceConfig = DistanceConfig(), exclude: Sequence[Box] = ()) -> float:
    """Depth of the ground at the box's bottom edge (where the object stands); NaN when it is not seen.

    Not seen: no class map, the box touches the image bottom (truncated: its bottom is not the contact),
    objects in front hide most of the edge, fewer than contact_min_pixels ground pixels in the band of
    contact_band rows below it, or a fit that does not recede upwards (inverse depth must grow downwards).
    """
    image_w, image_h = image_size
    depth_h, depth_w = depth.shape[:2]
    if class_ids is None or image_w <= 0 or image_h <= 0 or box[3] >= image_h - 2 or box[2] <= box[0]:
        return float("nan")
    if class_ids.shape[:2] != depth.shape[:2]:
        raise ValueError(f"class ids {class_ids.shape} and depth {depth.shape} differ in size")
    sx, sy = depth_w / image_w, depth_h / image_h
    bottom = box[3] * sy
    r0, c0 = int(math.floor(bottom)), max(0, int(math.floor(box[0] * sx)))
    r1, c1 = min(depth_h, r0 + config.contact_band), min(depth_w, int(math.ceil(box[2] * sx)))
    if r1 - r0 < 2 or c1 <= c0:
        return float("nan")
    visible = _visible_columns(c0, c1, exclude, sx)
    if visible.mean() < config.contact_min_visible:
        return float("nan")
    band = depth[r0:r1, c0:c1]
    ground = np.isin(class_ids[r0:r1, c0:c1], np.asarray(config.ground_classes)) & visible[None, :]
    ground &= np.isfinite(band) & (band > 0)
    if int(ground.sum()) < config.contact_min_pixels:
        return float("nan")
    rows = np.broadcast_to((np.arange(r0, r1, dtype=np.float64) + 0.5)[:, None], band.shape)[ground]
    fit = fit_inverse_depth_rows(rows, band[ground].astype(np.float64))
    if fit is None or fit[0] <= 0 or fit[0] * bottom + fit[1] <= 0:
        return float("nan")
    return 1.0 / (fit[0] * bottom + fit[1])


def ground_contact_distance(depth: np.ndarray, box: Box, image_size: tuple[int, int],
                            class_ids: np.ndarray | None = None, config: DistanceConfig = DistanceConfig(),
                            exclude: Sequence[Box] = ()) -> float:
    """Beyond the paper: contact_depth(), else (or nearer than contact_near_m) the in-box quantile.

    Near objects fill many depth pixels and their bottom edge is often a bumper above the ground, so
    their own depths are better there; far ones are a few blurred pixels, the ground below is not.
    """
    in_box = quantile_distance(depth, box, image_size, class_ids, config, exclude)
    if math.isfinite(in_box) and in_box < config.contact_near_m:
        return in_box
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ground = contact_depth(depth, box, image_size, class_ids, config, exclude)
    return ground if math.isfinite(ground) else in_box


METHODS = {"hierarchical": hierarchical_distance, "median": median_distance, "quantile": quantile_distance,
           "contact": ground_contact_distance}

