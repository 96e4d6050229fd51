"""Sensor effects for training frames: what a real camera does to the light after the lens (ground truth unchanged).

sensor_effects(image, rng, strength) -> image: BGR uint8 in, BGR uint8 of the same shape out, deterministic in
rng (a numpy Generator, or a seed / list of seeds, salted with SENSOR_SALT). strength in [0, 1]: 0 returns the
image unchanged (a copy); at strength s each effect is applied with probability s * p and its parameter drawn
from the range below at s (ranges reach out from "no change" linearly with s). Every parameter is drawn whether
or not its effect applies, so one effect's outcome never shifts another's draws. plan_effects gives the list of
(effect, parameters) sensor_effects applies; apply_effect applies one.

Effects, in the order a camera applies them (optics, sensor, image processor, encoder); p: probability at s = 1,
W: the image width, U(a, b): uniform:

- glare (p 0.2): a bloom at a point in the upper 60 % of the frame, radius U(0.05, 0.25) W, peak U(60, 200) s
  grey levels, warm white, with a faint veil 3x as wide; only brightens, by at most 1.15 peak.
- vignetting (p 0.4): gain 1 - a (r / r_corner)^2 about the centre, a = U(0.1, 0.45) s; only darkens, the
  corners by the factor 1 - a.
- motion blur (p 0.3): convolution with an anti-aliased line U(2, 2 + 10 s) W / 1280 px long at a random angle;
  keeps the mean, every pixel within its neighbourhood's min / max.
- exposure (p 0.5): every value times 2^e, e = U(-0.8, 0.8) s, clipped.
- white balance (p 0.5): blue and red times 1 + U(-0.15, 0.15) s each (green kept), clipped.
- noise (p 0.5): Gaussian read noise of std U(1, 1 + 7 s) grey levels, or (half of the time) Poisson shot noise
  at U(1.5, 1.5 + 8.5 / s) photons per grey level; zero mean.
- JPEG (p 0.4): re-encoded at quality round(95 - U(0, 65) s), i.e. 30-95 at s = 1.
"""
from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

SENSOR_SALT = 83
EFFECTS = ("glare", "vignetting", "motion_blur", "exposure", "white_balance", "noise", "jpeg")
PROBABILITY = {"glare": 0.2, "vignetting": 0.4, "motion_blur": 0.3, "exposure": 0.5, "white_balance": 0.5,
               "noise": 0.5, "jpeg": 0.4}
GLARE_RADIUS = (0.05, 0.25)      # of the width
GLARE_PEAK = (60.0, 200.0)       # grey levels at s = 1
GLARE_VEIL = 0.15                # the veil's peak, share of the bloom's (3x its radius)
GLARE_TINT = (0.85, 0.95, 1.0)   # B, G, R share of the peak (warm white)
VIGNETTE = (0.1, 0.45)
BLUR_PX = (2.0, 12.0)            # U(lo, lo + (hi - lo) s), at 1280 px wide
EXPOSURE_EV = 0.8
WB_GAIN = 0.15
NOISE_SIGMA = (1.0, 8.0)         # U(lo, lo + (hi - lo) s) grey levels
PHOTONS = (1.5, 8.5)             # U(lo, lo + hi / s) photons per grey level
JPEG_QUALITY = (95, 65)          # round(95 - U(0, 65) s)


def _generator(rng: Any) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    seed = [int(v) for v in rng] if isinstance(rng, (list, tuple)) else [int(rng)]
    return np.random.default_rng(seed + [SENSOR_SALT])


def plan_effects(rng: Any, strength: float, shape: tuple[int, ...]) -> list[tuple[str, dict]]:
    """The effects sensor_effects applies to an image of this shape, in order, with their parameters."""
    s = float(strength)
    if not (math.isfinite(s) and 0.0 <= s <= 1.0):
        raise ValueError(f"sensor effects strength {strength} must be in [0, 1]")
    g = _generator(rng)
    h, w = int(shape[0]), int(shape[1])
    draws = {name: g.random() for name in EFFECTS}
    params = {
        "glare": {"x": float(g.uniform(0, w)), "y": float(g.uniform(0, 0.6 * h)),
                  "radius": float(g.uniform(*GLARE_RADIUS) * w), "peak": float(g.uniform(*GLARE_PEAK) * s)},
        "vignetting": {"amount": float(g.uniform(*VIGNETTE) * s)},
        "motion_blur": {"length": float(g.uniform(BLUR_PX[0], BLUR_PX[0] + (BLUR_PX[1] - BLUR_PX[0]) * s) * w / 1280),
                        "angle": float(g.uniform(0, 180))},
        "exposure": {"gain": float(2.0 ** (g.uniform(-EXPOSURE_EV, EXPOSURE_EV) * s))},
        "white_balance": {"gains": (float(1 + g.uniform(-WB_GAIN, WB_GAIN) * s), 1.0,
                                    float(1 + g.uniform(-WB_GAIN, WB_GAIN) * s))},
        "noise": {"poisson": bool(g.random() < 0.5),
                  "sigma": float(g.uniform(NOISE_SIGMA[0], NOISE_SIGMA[0] + (NOISE_SIGMA[1] - NOISE_SIGMA[0]) * s)),
                  "photons": float(g.uniform(PHOTONS[0], PHOTONS[0] + PHOTONS[1] / max(s, 1e-6))),
                  "seed": int(g.integers(1 << 31))},
        "jpeg": {"quality": int(round(JPEG_QUALITY[0] - g.uniform(0, JPEG_QUALITY[1]) * s))},
    }
    return [(name, params[name]) for name in EFFECTS if draws[name] < s * PROBABILITY[name]]


def sensor_effects(image: np.ndarray, rng: Any, strength: float) -> np.ndarray:
    """The image through the sensor effects of plan_effects (module docstring); the input is not modified."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"sensor_effects needs an HxWx3 uint8 BGR image, got {image.shape} {image.dtype}")
    out = image.copy()
    for name, params in plan_effects(rng, strength, image.shape):
        out = apply_effect(out, name, params)
    return out


def apply_effect(image: np.ndarray, name: str, params: dict) -> np.ndarray:
    """One effect of the table on a BGR uint8 image -> a new BGR uint8 image of the same shape."""
    return _APPLY[name](image, **params)


def glare(image: np.ndarray, x: float, y: float, radius: float, peak: float) -> np.ndarray:
    """A bright bloom around (x, y) (the sun, a lamp) with a faint wide veil: added, saturating."""
    h, w = image.shape[:2]
    dx2 = ((np.arange(w, dtype=np.float32) - x) ** 2)[None, :]
    dy2 = ((np.arange(h, dtype=np.float32) - y) ** 2)[:, None]
    d2 = dx2 + dy2
    r = max(radius, 1.0)
    light = peak * (np.exp(-d2 / (2 * r * r)) + GLARE_VEIL * np.exp(-d2 / (18 * r * r)))
    add = light[..., None] * np.asarray(GLARE_TINT, np.float32)
    return np.clip(image.astype(np.float32) + add, 0, 255).round().astype(np.uint8)


def vignetting(image: np.ndarray, amount: float) -> np.ndarray:
    """Darker towards the corners: gain 1 - amount (r / r_corner)^2 about the centre."""
    h, w = image.shape[:2]
    xs = (np.arange(w, dtype=np.float32) - (w - 1) / 2) / (w / 2)
    ys = (np.arange(h, dtype=np.float32) - (h - 1) / 2) / (h / 2)
    gain = 1.0 - amount * (xs[None, :] ** 2 + ys[:, None] ** 2) / 2.0
    return np.clip(image.astype(np.float32) * gain[..., None], 0, 255).round().astype(np.uint8)


def motion_blur(image: np.ndarray, length: float, angle: float) -> np.ndarray:
    """Convolution with an anti-aliased line `length` px long at `angle` degrees (camera shake, ego motion)."""
    if length < 1.5:
        return image.copy()
    size = int(math.ceil(length)) | 1
    kernel = np.zeros((size, size), np.float32)
    c, half = (size - 1) / 2, (length - 1) / 2
    dx, dy = half * math.cos(math.radians(angle)), half * math.sin(math.radians(angle))
    p0 = (int(round((c - dx) * 16)), int(round((c - dy) * 16)))
    p1 = (int(round((c + dx) * 16)), int(round((c + dy) * 16)))
    cv2.line(kernel, p0, p1, 1.0, 1, cv2.LINE_AA, shift=4)
    kernel /= max(float(kernel.sum()), 1e-6)
    return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT)


def exposure(image: np.ndarray, gain: float) -> np.ndarray:
    """Over / under exposure: every value times gain, clipped."""
    return np.clip(image.astype(np.float32) * gain, 0, 255).round().astype(np.uint8)


def white_balance(image: np.ndarray, gains: tuple[float, float, float]) -> np.ndarray:
    """Per-channel (B, G, R) gains, clipped."""
    return np.clip(image.astype(np.float32) * np.asarray(gains, np.float32), 0, 255).round().astype(np.uint8)


def noise(image: np.ndarray, poisson: bool, sigma: float, photons: float, seed: int) -> np.ndarray:
    """Gaussian read noise of std sigma, or photon shot noise (Poisson) at `photons` photons per grey level."""
    g = np.random.default_rng(seed)
    img = image.astype(np.float32)
    if poisson:
        out = g.poisson(img * photons).astype(np.float32) / photons
    else:
        out = img + g.standard_normal(img.shape, np.float32) * sigma
    return np.clip(out, 0, 255).round().astype(np.uint8)


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """Re-encoded as JPEG at `quality` (block artefacts, chroma subsampling)."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(np.clip(quality, 5, 100))])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


_APPLY = {"glare": glare, "vignetting": vignetting, "motion_blur": motion_blur, "exposure": exposure,
          "white_balance": white_balance, "noise": noise, "jpeg": jpeg}
