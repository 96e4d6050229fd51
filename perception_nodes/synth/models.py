"""3D models of vehicles and roadside furniture as lists of boxes in a local frame.

Local frame: x right, y up, z forward along the object's heading, origin at the rear-centre on
the ground. Faces carry "layers": rectangles in face coordinates (s along the face's first axis,
t upwards, both 0..1) for windows, lights, plates; a layer colour of None marks a light (emissive).
"""
from __future__ import annotations

from dataclasses import dataclass, field

Rect = tuple[float, float, float, float]          # s0, t0, s1, t1


@dataclass
class Box:
    x0: float
    x1: float
    y0: float
    y1: float
    z0: float
    z1: float
    color: tuple[int, int, int]
    # face name ("rear", "front", "left", "right", "top") -> [(rect, colour, emissive)]
    layers: dict[str, list[tuple[Rect, tuple[int, int, int], bool]]] = field(default_factory=dict)
    top: bool = True           # draw the top face (off for parts hidden under a body)


GLASS = (45, 40, 35)
TYRE = (22, 22, 24)
DARK = (35, 35, 38)


def _shade(color: tuple, f: float) -> tuple[int, int, int]:
    return tuple(int(min(255, c * f)) for c in color)


CAR_STYLES = {   # name -> (height factor, cabin start / end as share of length, body-top share of height)
    "sedan": (1.0, 0.18, 0.78, 0.52), "hatch": (1.02, 0.05, 0.75, 0.55), "suv": (1.15, 0.06, 0.8, 0.58),
    "van": (1.3, 0.02, 0.82, 0.5),
    # the parked cars' extra shapes (World(parked=True)): long roof, low coupe, pickup (open bed behind the cab)
    "estate": (1.02, 0.03, 0.8, 0.52), "coupe": (0.9, 0.25, 0.72, 0.55), "pickup": (1.18, 0.5, 0.8, 0.55),
}
BASE_STYLES = ("sedan", "sedan", "hatch", "hatch", "suv", "van")
PARKED_STYLES = BASE_STYLES + ("estate", "estate", "coupe", "pickup")


def car(w: float, length: float, h: float, paint: tuple, rng, styles: tuple[str, ...] = BASE_STYLES) -> list[Box]:
    style = CAR_STYLES[rng.choice(list(styles))]
    h *= style[0]
    body_top = style[3] * h + 0.1
    tail = (40, 40, 170)
    boxes = [
        Box(-w / 2, w / 2, 0.28, body_top, 0.0, length, paint, {
            "rear": [((0.04, 0.55, 0.2, 0.85), tail, True), ((0.8, 0.55, 0.96, 0.85), tail, True),
                     ((0.38, 0.2, 0.62, 0.42), (210, 210, 210), False), ((0.0, 0.0, 1.0, 0.16), _shade(paint, 0.55), False)],
            "front": [((0.05, 0.55, 0.24, 0.8), (200, 200, 190), True), ((0.76, 0.55, 0.95, 0.8), (200, 200, 190), True),
                      ((0.3, 0.3, 0.7, 0.6), DARK, False), ((0.4, 0.05, 0.6, 0.25), (210, 210, 210), False)],
            "left": [((0.05, 0.05, 0.95, 0.25), _shade(paint, 0.6), False)],
            "right": [((0.05, 0.05, 0.95, 0.25), _shade(paint, 0.6), False)],
        }),
        Box(-w / 2 + 0.1, w / 2 - 0.1, body_top, h, style[1] * length, style[2] * length, paint, {
            "rear": [((0.07, 0.1, 0.93, 0.88), GLASS, False)],
            "front": [((0.05, 0.08, 0.95, 0.9), GLASS, False)],
            "left": [((0.05, 0.12, 0.47, 0.88), GLASS, False), ((0.53, 0.12, 0.95, 0.88), GLASS, False)],
            "right": [((0.05, 0.12, 0.47, 0.88), GLASS, False), ((0.53, 0.12, 0.95, 0.88), GLASS, False)],
        }),
    ]
    return boxes + _wheels(w, length, 0.32, (0.14, 0.8))


def _wheels(w: float, length: float, r: float, at: tuple[float, ...]) -> list[Box]:
    """One dark box per axle (tyres plus the shadowed under-body between them): few faces to draw."""
    return [Box(-w / 2 + 0.02, w / 2 - 0.02, 0.0, 2 * r, zf * length - r, zf * length + r, TYRE, top=False) for zf in at]


def bus(w: float, length: float, h: float, paint: tuple, rng) -> list[Box]:
    side_windows = [((0.04 + i * 0.12, 0.5, 0.14 + i * 0.12, 0.86), GLASS, False) for i in range(8)]
    boxes = [Box(-w / 2, w / 2, 0.32, h, 0.0, length, paint, {
        "rear": [((0.1, 0.6, 0.9, 0.9), GLASS, False), ((0.05, 0.1, 0.16, 0.28), (40, 40, 180), True),
                 ((0.84, 0.1, 0.95, 0.28), (40, 40, 180), True), ((0.4, 0.05, 0.6, 0.14), (210, 210, 210), False)],
        "front": [((0.04, 0.42, 0.96, 0.93), GLASS, False), ((0.06, 0.08, 0.2, 0.18), (200, 200, 190), True),
                  ((0.8, 0.08, 0.94, 0.18), (200, 200, 190), True), ((0.3, 0.94, 0.7, 0.99), (40, 160, 230), True)],
        "left": side_windows, "right": side_windows + [((0.05, 0.05, 0.12, 0.86), GLASS, False)],
    })]
    return boxes + _wheels(w, length, 0.48, (0.2, 0.78))


def truck(w: float, length: float, h: float, paint: tuple, rng) -> list[Box]:
    cab_len = 2.3
    cargo = tuple(int(v) for v in rng.choice([(200, 200, 200), (180, 180, 185), (60, 90, 150), (50, 110, 60)]))
    boxes = [
        Box(-w / 2, w / 2, 0.95, h, 0.0, length - cab_len - 0.2, cargo, {
            "rear": [((0.49, 0.03, 0.51, 0.97), _shade(cargo, 0.6), False), ((0.02, 0.03, 0.04, 0.97), _shade(cargo, 0.7), False),
                     ((0.96, 0.03, 0.98, 0.97), _shade(cargo, 0.7), False)],
        }),
        Box(-w / 2 + 0.05, w / 2 - 0.05, 0.5, 2.9, length - cab_len, length, paint, {
            "front": [((0.05, 0.5, 0.95, 0.92), GLASS, False), ((0.05, 0.06, 0.2, 0.16), (200, 200, 190), True),
                      ((0.8, 0.06, 0.95, 0.16), (200, 200, 190), True), ((0.3, 0.1, 0.7, 0.4), DARK, False)],
            "left": [((0.55, 0.55, 0.95, 0.9), GLASS, False)], "right": [((0.55, 0.55, 0.95, 0.9), GLASS, False)],
        }),
        Box(-w / 2 + 0.25, w / 2 - 0.25, 0.45, 0.95, 0.05, length, DARK, top=False),
        Box(-w / 2 + 0.1, w / 2 - 0.1, 0.42, 0.62, 0.0, 0.08, DARK, {
            "rear": [((0.0, 0.0, 0.12, 1.0), (40, 40, 180), True), ((0.88, 0.0, 1.0, 1.0), (40, 40, 180), True),
                     ((0.42, 0.0, 0.58, 1.0), (40, 170, 220), False)],
        }),
    ]
    return boxes + _wheels(w, length, 0.5, (0.12, 0.28, 0.85))


VEHICLE_DIMS = {   # kind -> (w range, length range, height range)
    "car": ((1.7, 1.9), (4.0, 4.9), (1.4, 1.65)),
    "bus": ((2.5, 2.55), (10.5, 12.5), (3.0, 3.3)),
    "truck": ((2.45, 2.55), (7.5, 10.0), (3.4, 3.9)),
}
BUILDERS = {"car": car, "bus": bus, "truck": truck}
CAR_PAINTS = [(200, 200, 200), (30, 30, 30), (90, 90, 95), (150, 150, 155), (40, 40, 160), (150, 70, 20),
              (40, 90, 40), (230, 230, 235), (40, 140, 200), (70, 50, 120), (20, 60, 110)]
# more paints for the parked cars: reds, yellow, beige, dark blue, teal, brown, orange, metallic blue (BGR)
EXTRA_PAINTS = [(30, 30, 200), (20, 20, 130), (40, 200, 230), (150, 190, 210), (90, 40, 20), (120, 130, 30),
                (30, 60, 90), (20, 120, 240), (170, 110, 60), (60, 60, 60), (180, 180, 175)]
BUS_PAINTS = [(40, 40, 190), (30, 170, 230), (220, 220, 220), (150, 90, 20), (60, 130, 60)]
