"""Icons of the HUD panel, drawn with OpenCV primitives (no image assets to ship or license).

sign_icon(sign_type, size) draws each of the 15 sign classes the way a driver knows it (octagon, inverted
triangle, prohibition rings, blue mandatory disc, speed-limit numbers); light_icon(state, size) draws a
three-lamp signal head with the active lamp lit. Both return size x size BGR uint8 images on a transparent-
looking dark background that the panel pastes as is.
"""
from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from perception_nodes.classes import LIGHT_GREEN, LIGHT_OFF, LIGHT_RED, LIGHT_YELLOW, SIGN_NAMES

BACKGROUND = (40, 40, 40)
RED = (40, 40, 220)
WHITE = (255, 255, 255)
BLACK = (20, 20, 20)
BLUE = (180, 90, 20)
AA = cv2.LINE_AA


def _canvas(size: int) -> np.ndarray:
    return np.full((size, size, 3), BACKGROUND, np.uint8)


def _ring(img: np.ndarray, fill: tuple[int, int, int], ring: tuple[int, int, int] | None) -> tuple[int, int]:
    """Disc (optionally with a ring) filling the icon; returns (centre, radius)."""
    s = img.shape[0]
    c, r = s // 2, int(s * 0.46)
    if ring is not None:
        cv2.circle(img, (c, c), r, ring, -1, AA)
        cv2.circle(img, (c, c), int(r * 0.78), fill, -1, AA)
    else:
        cv2.circle(img, (c, c), r, fill, -1, AA)
    return c, r


def _slash(img: np.ndarray) -> None:
    s = img.shape[0]
    a, b = int(s * 0.22), int(s * 0.78)
    cv2.line(img, (a, a), (b, b), RED, max(2, s // 11), AA)


def _centred_text(img: np.ndarray, text: str, colour: tuple[int, int, int], width_share: float) -> None:
    s = img.shape[0]
    thickness = max(1, s // 24)
    base = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, 1.0, thickness)[0]
    scale = width_share * s / base[0]
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, thickness)
    cv2.putText(img, text, ((s - tw) // 2, (s + th) // 2), cv2.FONT_HERSHEY_DUPLEX, scale, colour, thickness, AA)


def _arrow_up(img: np.ndarray, colour: tuple[int, int, int]) -> None:
    s = img.shape[0]
    t = max(2, s // 12)
    cv2.line(img, (s // 2, int(s * 0.75)), (s // 2, int(s * 0.35)), colour, t, AA)
    head = np.array([[s // 2, int(s * 0.22)], [int(s * 0.36), int(s * 0.40)], [int(s * 0.64), int(s * 0.40)]])
    cv2.fillPoly(img, [head], colour, AA)


def _arrow_turn_left(img: np.ndarray, colour: tuple[int, int, int]) -> None:
    """Up from the bottom, then a left turn: the no-left-turn symbol (mirrored for right)."""
    s = img.shape[0]
    t = max(2, s // 12)
    x, y = int(s * 0.58), int(s * 0.45)
    cv2.line(img, (x, int(s * 0.75)), (x, y), colour, t, AA)
    cv2.line(img, (x, y), (int(s * 0.36), y), colour, t, AA)
    head = np.array([[int(s * 0.22), y], [int(s * 0.38), int(y - s * 0.13)], [int(s * 0.38), int(y + s * 0.13)]])
    cv2.fillPoly(img, [head], colour, AA)


def _arrow_u_turn(img: np.ndarray, colour: tuple[int, int, int]) -> None:
    s = img.shape[0]
    t = max(2, s // 12)
    left, right, top = int(s * 0.38), int(s * 0.62), int(s * 0.40)
    cv2.line(img, (right, int(s * 0.75)), (right, top), colour, t, AA)
    cv2.ellipse(img, ((left + right) // 2, top), ((right - left) // 2, int(s * 0.12)), 0, 180, 360, colour, t, AA)
    cv2.line(img, (left, top), (left, int(s * 0.58)), colour, t, AA)
    head = np.array([[left, int(s * 0.72)], [int(left - s * 0.11), int(s * 0.56)], [int(left + s * 0.11), int(s * 0.56)]])
    cv2.fillPoly(img, [head], colour, AA)


def _stop(img: np.ndarray) -> None:
    s = img.shape[0]
    c, r = s / 2, s * 0.47
    pts = [(c + r * math.cos(math.radians(22.5 + 45 * k)), c + r * math.sin(math.radians(22.5 + 45 * k)))
           for k in range(8)]
    octagon = np.array(pts, np.int32)
    cv2.fillPoly(img, [octagon], WHITE, AA)
    inner = np.array([(c + (x - c) * 0.88, c + (y - c) * 0.88) for x, y in pts], np.int32)
    cv2.fillPoly(img, [inner], RED, AA)
    _centred_text(img, "STOP", WHITE, 0.66)


def _give_way(img: np.ndarray) -> None:
    s = img.shape[0]
    outer = np.array([[int(s * 0.05), int(s * 0.12)], [int(s * 0.95), int(s * 0.12)], [s // 2, int(s * 0.92)]])
    inner = np.array([[int(s * 0.22), int(s * 0.22)], [int(s * 0.78), int(s * 0.22)], [s // 2, int(s * 0.70)]])
    cv2.fillPoly(img, [outer], RED, AA)
    cv2.fillPoly(img, [inner], WHITE, AA)


def _no_turn(img: np.ndarray, right: bool) -> None:
    _ring(img, WHITE, RED)
    arrow = np.full_like(img, 0)
    _arrow_turn_left(arrow, (255, 255, 255))
    if right:
        arrow = cv2.flip(arrow, 1)
    img[arrow[:, :, 0] > 127] = BLACK
    _slash(img)


def _no_stopping(img: np.ndarray) -> None:
    s = img.shape[0]
    _ring(img, BLUE, RED)
    a, b, t = int(s * 0.24), int(s * 0.76), max(2, s // 11)
    cv2.line(img, (a, a), (b, b), RED, t, AA)
    cv2.line(img, (a, b), (b, a), RED, t, AA)


def _no_entry(img: np.ndarray) -> None:
    s = img.shape[0]
    _ring(img, RED, None)
    cv2.rectangle(img, (int(s * 0.2), int(s * 0.42)), (int(s * 0.8), int(s * 0.58)), WHITE, -1)


def _ahead_only(img: np.ndarray) -> None:
    _ring(img, BLUE, None)
    _arrow_up(img, WHITE)


def _no_u_turn(img: np.ndarray) -> None:
    _ring(img, WHITE, RED)
    _arrow_u_turn(img, BLACK)
    _slash(img)


def _speed_limit(img: np.ndarray, limit: str) -> None:
    _ring(img, WHITE, RED)
    _centred_text(img, limit, BLACK, 0.5 if len(limit) < 3 else 0.6)


def _unknown(img: np.ndarray) -> None:
    s = img.shape[0]
    cv2.circle(img, (s // 2, s // 2), int(s * 0.44), (120, 120, 120), max(1, s // 30), AA)
    _centred_text(img, "?", (160, 160, 160), 0.25)


def _draw_sign(img: np.ndarray, name: str) -> None:
    simple = {"stop": _stop, "give_way": _give_way, "no_stopping": _no_stopping, "no_entry": _no_entry,
              "ahead_only": _ahead_only, "no_u_turn": _no_u_turn}
    if name in simple:
        simple[name](img)
    elif name in ("no_left_turn", "no_right_turn"):
        _no_turn(img, right=name == "no_right_turn")
    elif name.startswith("speed_limit_"):
        _speed_limit(img, name.rsplit("_", 1)[1])
    else:
        _unknown(img)


@functools.lru_cache(maxsize=64)
def _sign_icon_cached(sign_type: int, size: int) -> np.ndarray:
    img = _canvas(size)
    name = SIGN_NAMES[sign_type] if 0 < sign_type < len(SIGN_NAMES) else "none"
    _draw_sign(img, name)
    img.setflags(write=False)
    return img


def sign_icon(sign_type: int, size: int = 96) -> np.ndarray:
    """size x size BGR icon of a SIGN_* value (a grey '?' for none / unknown). Read-only, cached."""
    return _sign_icon_cached(int(sign_type), int(size))


LAMP_COLOURS = {LIGHT_RED: (50, 50, 255), LIGHT_YELLOW: (0, 210, 255), LIGHT_GREEN: (90, 220, 60)}


@functools.lru_cache(maxsize=16)
def _light_icon_cached(state: int, size: int) -> np.ndarray:
    img = _canvas(size)
    w, h = int(size * 0.40), int(size * 0.94)
    x0, y0 = (size - w) // 2, (size - h) // 2
    known = state in (LIGHT_RED, LIGHT_YELLOW, LIGHT_GREEN, LIGHT_OFF)
    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (15, 15, 15) if known else (70, 70, 70), -1)
    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), (110, 110, 110), max(1, size // 48))
    r = int(w * 0.36)
    for k, lamp in enumerate((LIGHT_RED, LIGHT_YELLOW, LIGHT_GREEN)):
        centre = (size // 2, int(y0 + h * (k + 0.5) / 3))
        colour = LAMP_COLOURS[lamp]
        lit = colour if lamp == state else tuple(int(v * 0.22) for v in colour)
        cv2.circle(img, centre, r, lit, -1, AA)
        if lamp == state:  # a halo makes the lit lamp obvious on small screens
            cv2.circle(img, centre, r + max(2, size // 32), colour, max(1, size // 48), AA)
    if not known:
        _centred_text(img, "?", WHITE, 0.22)
    img.setflags(write=False)
    return img


def light_icon(state: int, size: int = 96) -> np.ndarray:
    """size x size BGR signal head for a LIGHT_* value; LIGHT_UNKNOWN draws a grey head with '?'."""
    return _light_icon_cached(int(state), int(size))


# the panel's word and colour for each light state
LIGHT_STATUS = {
    LIGHT_GREEN: ("PASS", (90, 220, 60)),
    LIGHT_YELLOW: ("WARNING", (0, 210, 255)),
    LIGHT_RED: ("STOP", (50, 50, 255)),
    LIGHT_OFF: ("OFF", (170, 170, 170)),
}
NO_LIGHT = ("NO LIGHT", (120, 120, 120))


def light_status(state: int) -> tuple[str, tuple[int, int, int]]:
    """(word, BGR colour) shown beside the light icon."""
    return LIGHT_STATUS.get(int(state), NO_LIGHT)
