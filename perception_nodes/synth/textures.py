"""Procedural textures of traffic signs and traffic-light heads (BGR + alpha, cached).

Signs follow the real (Vienna-convention) designs so that classes differ where real ones do:
shape, rim and field colours, glyphs and digits.
"""
from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

from .. import classes as C

S = 128                                   # texture size (px)
RED = (40, 30, 200)
BLUE = (170, 80, 20)
WHITE = (235, 235, 235)
BLACK = (25, 25, 25)
YELLOW = (30, 190, 240)


def _circle_sign(field: tuple, rim: tuple | None) -> tuple[np.ndarray, np.ndarray]:
    img = np.zeros((S, S, 3), np.uint8)
    alpha = np.zeros((S, S), np.uint8)
    c, r = (S // 2, S // 2), S // 2 - 2
    cv2.circle(alpha, c, r, 255, -1, cv2.LINE_AA)
    cv2.circle(img, c, r, rim or field, -1, cv2.LINE_AA)
    if rim is not None:
        cv2.circle(img, c, int(r * 0.80), field, -1, cv2.LINE_AA)
    return img, alpha


def _arrow(img: np.ndarray, pts: list, color: tuple, thick: int, head: float = 16) -> None:
    """Polyline with a filled arrow head at its last point."""
    p = np.array(pts, np.float64)
    cv2.polylines(img, [np.round(p[:-1].tolist() + [p[-1] - (p[-1] - p[-2]) / max(np.linalg.norm(p[-1] - p[-2]), 1e-6) * head * 0.8]).astype(np.int32)],
                  False, color, thick, cv2.LINE_AA)
    d = (p[-1] - p[-2]) / max(np.linalg.norm(p[-1] - p[-2]), 1e-6)
    nrm = np.array([-d[1], d[0]])
    tri = np.array([p[-1], p[-1] - d * head * 1.4 + nrm * head, p[-1] - d * head * 1.4 - nrm * head])
    cv2.fillPoly(img, [np.round(tri).astype(np.int32)], color, cv2.LINE_AA)


def _slash(img: np.ndarray) -> None:
    a = S * 0.5 + S * 0.36 * np.array([-math.cos(math.pi / 4), -math.sin(math.pi / 4)])
    b = S * 0.5 + S * 0.36 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    cv2.line(img, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), RED, 12, cv2.LINE_AA)


def _turn_glyph(img: np.ndarray, left: bool) -> None:
    sgn = -1 if left else 1
    pts = [(64 + 4 * -sgn, 104), (64 + 4 * -sgn, 56), (64 + 4 * -sgn + sgn * 6, 44), (64 + sgn * 34, 44)]
    _arrow(img, pts, BLACK, 10)


def _u_turn_glyph(img: np.ndarray) -> None:
    t = np.linspace(0, math.pi, 12)
    arc = [(64 + 16 * math.cos(a), 52 - 16 * math.sin(a)) for a in t]
    pts = [(80, 100), (80, 52)] + arc[1:] + [(48, 72)]
    _arrow(img, pts, BLACK, 9, head=13)


def _text(img: np.ndarray, text: str, color: tuple, height_frac: float, thick: int) -> None:
    font = cv2.FONT_HERSHEY_DUPLEX
    (tw, th), _ = cv2.getTextSize(text, font, 1.0, thick)
    scale = min(S * height_frac / th, S * 0.78 / tw)
    (tw, th), _ = cv2.getTextSize(text, font, scale, thick)
    cv2.putText(img, text, ((S - tw) // 2, (S + th) // 2), font, scale, color, thick, cv2.LINE_AA)


@lru_cache(maxsize=None)
def sign_texture(sign_type: int) -> tuple[np.ndarray, np.ndarray]:
    """(bgr, alpha) of sign type classes.SIGN_* (front face)."""
    name = C.SIGN_NAMES[sign_type]
    if name == "stop":
        img = np.zeros((S, S, 3), np.uint8)
        alpha = np.zeros((S, S), np.uint8)
        ang = np.pi / 8 + np.arange(8) * np.pi / 4
        oct_ = lambda r: np.round(np.stack([64 + r * np.cos(ang), 64 + r * np.sin(ang)], 1)).astype(np.int32)
        cv2.fillPoly(alpha, [oct_(63)], 255, cv2.LINE_AA)
        cv2.fillPoly(img, [oct_(63)], WHITE, cv2.LINE_AA)
        cv2.fillPoly(img, [oct_(57)], RED, cv2.LINE_AA)
        _text(img, "STOP", WHITE, 0.26, 4)
    elif name == "give_way":
        img = np.zeros((S, S, 3), np.uint8)
        alpha = np.zeros((S, S), np.uint8)
        tri = lambda m: np.round(np.array([[2 + m * 1.7, 8 + m], [S - 2 - m * 1.7, 8 + m], [64, S - 6 - m * 2]])).astype(np.int32)
        cv2.fillPoly(alpha, [tri(0)], 255, cv2.LINE_AA)
        cv2.fillPoly(img, [tri(0)], RED, cv2.LINE_AA)
        cv2.fillPoly(img, [tri(13)], WHITE, cv2.LINE_AA)
    elif name in ("no_left_turn", "no_right_turn"):
        img, alpha = _circle_sign(WHITE, RED)
        _turn_glyph(img, left=name == "no_left_turn")
        _slash(img)
    elif name == "no_u_turn":
        img, alpha = _circle_sign(WHITE, RED)
        _u_turn_glyph(img)
        _slash(img)
    elif name == "no_stopping":
        img, alpha = _circle_sign(BLUE, RED)
        _slash(img)
        cv2.line(img, (int(64 - 36 * 0.707), int(64 + 36 * 0.707)), (int(64 + 36 * 0.707), int(64 - 36 * 0.707)), RED, 12, cv2.LINE_AA)
    elif name == "no_entry":
        img, alpha = _circle_sign(RED, None)
        cv2.rectangle(img, (20, 54), (108, 74), WHITE, -1, cv2.LINE_AA)
    elif name == "ahead_only":
        img, alpha = _circle_sign(BLUE, None)
        _arrow(img, [(64, 106), (64, 24)], WHITE, 14, head=18)
    elif name.startswith("speed_limit_"):
        img, alpha = _circle_sign(WHITE, RED)
        _text(img, name.rsplit("_", 1)[1], BLACK, 0.42, 6)
    else:
        raise ValueError(f"unknown sign type {sign_type}")
    return img, alpha


@lru_cache(maxsize=None)
def sign_back_texture(shape_of: int) -> tuple[np.ndarray, np.ndarray]:
    """Grey back of a sign with the same outline."""
    _, alpha = sign_texture(shape_of)
    img = np.zeros((S, S, 3), np.uint8)
    img[:] = (120, 120, 125)
    return img, alpha


@lru_cache(maxsize=None)
def light_texture(state: int, ambient_q: int, night: bool) -> tuple[np.ndarray, np.ndarray]:
    """Vertical 3-lamp head (red top, yellow middle, green bottom), lit per state.

    ambient_q: ambient brightness in 1/20 steps (housing and unlit lamps are darkened with it,
    the lit lamp is emissive and is not)."""
    w, h = 48, 128
    amb = ambient_q / 20.0
    img = np.zeros((h, w, 3), np.uint8)
    alpha = np.full((h, w), 255, np.uint8)
    img[:] = np.array((30, 32, 30)) * amb
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), tuple(int(v * amb) for v in (60, 60, 55)), 3)
    lamps = {C.LIGHT_RED: ((30, 30, 255), 22), C.LIGHT_YELLOW: ((20, 190, 255), 64), C.LIGHT_GREEN: ((140, 255, 60), 106)}
    for lamp_state, (color, cy) in lamps.items():
        if state == lamp_state:
            col = color if not night else tuple(min(255, int(v * 0.8 + 70)) for v in color)
            cv2.circle(img, (w // 2, cy), 17, col, -1, cv2.LINE_AA)
            cv2.circle(img, (w // 2, cy), 8, (235, 245, 250), -1, cv2.LINE_AA)
        else:
            dim = tuple(int(v * 0.18 * amb + 12) for v in color)
            cv2.circle(img, (w // 2, cy), 17, dim, -1, cv2.LINE_AA)
        # visor above each lamp
        cv2.ellipse(img, (w // 2, cy - 4), (20, 16), 0, 200, 340, (10, 10, 10), 3, cv2.LINE_AA)
    return img, alpha
