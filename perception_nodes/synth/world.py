"""Procedural road world: scene configuration, road geometry, actors, the ego's motion, the lights' cycles.

A World is a long road with lazily generated roadside chunks (buildings, trees, poles, signs,
lights, pedestrians) plus moving vehicles. render.render_world(world, t, camera) places the ego camera
where its motion (cruise, stops at red lights) has taken it by time t and renders every buffer; this
module does not know the renderer. A single scene (drive.render_scene) is a World seen at t = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .. import classes as C
from . import models as M
from .dice import Dice

CHUNK = 40.0            # roadside generation unit [m]
TRACK_DT = 0.1          # ego motion integration step [s]
VIEW_FAR = 300.0        # objects beyond this are not drawn
GROUND_FAR = 1000.0
SIDE_Y = 0.15           # kerb height: sidewalks and verges are raised
TERRAIN = 9
TOD_AMBIENT = {"day": (0.85, 1.1), "dusk": (0.42, 0.6), "night": (0.16, 0.26)}


@dataclass
class RoadConfig:
    n_lanes: int
    lane_w: float
    ego_lane: int
    unmarked: bool
    bidirectional: bool
    markings: list[str]              # per boundary 0..n: "solid" | "dashed" | "none"
    marking_color: tuple[int, int, int]
    centre_color: tuple[int, int, int]
    dash_len: float
    dash_gap: float
    shoulder_l: float
    shoulder_r: float
    sidewalk_l: float
    sidewalk_r: float
    urban: bool
    k0: float
    k_amp: float
    k_period: float
    k_phase: float
    time_of_day: str
    ambient: float
    road_color: tuple[int, int, int]
    sidewalk_color: tuple[int, int, int]
    terrain_color: tuple[int, int, int]
    noise: float
    blur: float
    ego_speed: float
    drift_amp: float
    drift_phase: float
    crosswalks: bool = True
    fog_dist: float = 2000.0          # e-folding distance of haze [m]
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)   # white-balance gains (B, G, R)
    wear: float = 0.0                 # 0 fresh paint .. 0.5 faded markings
    tracks: bool = False              # darker tyre tracks in each lane
    track_shade: float = 0.94         # their brightness relative to the road
    surface: str = "asphalt"          # "asphalt" | "concrete" (light grey; the wide world only)
    left_edge_color: tuple[int, int, int] | None = None   # None: marking_color (US divided roads: yellow)
    double_centre: bool = False       # a solid centre line drawn double
    paving: float = 0.0               # sidewalk paving slabs of this size [m] with darker joints; 0 flat
    parking_l: bool = False           # a parking lane at the left / right kerb (World(parked=True))
    parking_r: bool = False


YELLOW = (40, 190, 230)  # BGR of yellow road paint


def widen_config(cfg: RoadConfig, rng: Dice) -> RoadConfig:
    """The wide world's road: real surfaces and marking styles the base world lacks (light concrete with
    dark tyre stains, a yellow left edge on one-way roads, double centre lines), from their own dice so
    that the rest of the scene (layout, actors, light) is the base world's for the same seed."""
    changes: dict = {}
    if rng.random() < 0.3:
        grey = float(rng.uniform(135, 195))
        changes.update(surface="concrete", road_color=_col(rng, (grey * 0.96, grey * 0.99, grey), 3),
                       tracks=rng.random() < 0.7, track_shade=float(rng.uniform(0.72, 0.9)))
    if not cfg.bidirectional and cfg.markings[0] != "none" and rng.random() < 0.35:
        changes.update(left_edge_color=_col(rng, YELLOW, 8), markings=["solid"] + cfg.markings[1:])
    if cfg.bidirectional and rng.random() < 0.5:
        centre = cfg.n_lanes // 2
        changes.update(double_centre=True, markings=cfg.markings[:centre] + ["solid"] + cfg.markings[centre + 1:],
                       centre_color=YELLOW if rng.random() < 0.7 else cfg.centre_color)
    if rng.random() < 0.3:
        changes.update(wear=float(rng.uniform(0.2, 0.55)))
    if (cfg.sidewalk_l or cfg.sidewalk_r) and rng.random() < 0.6:  # grey paving close to the road's grey
        road_grey = float(np.mean(changes.get("road_color", cfg.road_color)))
        changes.update(paving=float(rng.uniform(0.3, 1.0)),
                       sidewalk_color=_grey(rng, min(road_grey + float(rng.uniform(-10, 35)), 215), 5))
    return replace(cfg, **changes)


PARKING_SHARE = {True: 0.65, False: 0.35}   # urban / rural: share of kerbs (sides with a sidewalk) with parking
PARKING_LANE = (2.1, 2.6)    # its width [m] (the shoulder, widened where narrower)
PARKED_FILL = 0.75           # share of the slots along a parking lane that hold a car
PARKED_GAP = (1.05, 3.0)     # gap between parked cars [m] (the renderer drops cars closer than 1 m in a
                             # lane); an empty slot is 3-8 m
PARKED_KERB = (0.12, 0.4)    # a parked car's side from the kerb [m]
PARKED_RANGE = (-35.0, 160.0)  # arc lengths along which cars are parked at t = 0 [m]
PARKED_TID = 500             # parked cars' track ids from here


def park_config(cfg: RoadConfig, rng: Dice) -> RoadConfig:
    """Parking lanes at the kerbs (sides with a sidewalk): the shoulder there widened to a parking lane."""
    changes: dict = {}
    for side, walk, shoulder in (("l", cfg.sidewalk_l, cfg.shoulder_l), ("r", cfg.sidewalk_r, cfg.shoulder_r)):
        lane_w = float(rng.uniform(*PARKING_LANE))
        if walk > 0 and rng.random() < PARKING_SHARE[cfg.urban]:
            changes[f"parking_{side}"] = True
            changes[f"shoulder_{side}"] = max(shoulder, lane_w)
    return replace(cfg, **changes)


def _col(rng: Dice, base: tuple, jitter: float) -> tuple[int, int, int]:
    return tuple(int(min(max(b + rng.normal(0, jitter), 0), 255)) for b in base)


def _grey(rng: Dice, level: float, tint: float) -> tuple[int, int, int]:
    return tuple(int(min(max(level + rng.normal(0, tint), 0), 255)) for _ in range(3))


def make_config(rng: Dice) -> RoadConfig:
    n = int(rng.choice([1, 2, 2, 3, 3, 4]))
    unmarked = bool(rng.random() < 0.2)
    bidir = n >= 2 and rng.random() < 0.5
    inner = []
    for j in range(1, n):
        centre = bidir and j == n // 2
        inner.append("solid" if (centre and rng.random() < 0.5) or rng.random() < 0.15 else "dashed")
    def edge() -> str:
        return "solid" if rng.random() < 0.85 else "none"

    markings = [edge()] + inner + [edge()]
    if unmarked:
        markings = ["none"] * (n + 1)
    ego_lane = int(rng.integers(n // 2 if bidir else 0, n))
    tod = str(rng.choice(["day", "dusk", "night"], p=[0.6, 0.2, 0.2]))
    urban = bool(rng.random() < 0.6)
    straight = rng.random() < 0.4
    grey = float(rng.uniform(70, 120))
    return RoadConfig(
        n_lanes=n, lane_w=float(rng.uniform(2.9, 3.75)), ego_lane=ego_lane, unmarked=unmarked,
        bidirectional=bool(bidir), markings=markings,
        marking_color=(225, 225, 225) if rng.random() < 0.9 else (40, 190, 230),
        centre_color=(40, 190, 230) if bidir and rng.random() < 0.3 else (225, 225, 225),
        dash_len=float(rng.uniform(2.0, 4.0)), dash_gap=float(rng.uniform(4.0, 9.0)),
        shoulder_l=float(rng.uniform(0.2, 0.8)),
        shoulder_r=float(rng.choice([rng.uniform(0.2, 0.8), rng.uniform(2.0, 2.6)])),
        sidewalk_l=float(rng.uniform(1.5, 4.0)) if rng.random() < (0.8 if urban else 0.3) else 0.0,
        sidewalk_r=float(rng.uniform(1.5, 4.0)) if rng.random() < (0.9 if urban else 0.4) else 0.0,
        urban=urban,
        k0=0.0 if straight else float(rng.uniform(-1 / 180, 1 / 180)),
        k_amp=0.0 if straight else float(rng.uniform(0, 1 / 300)),
        k_period=float(rng.uniform(150, 500)), k_phase=float(rng.uniform(0, 2 * math.pi)),
        time_of_day=tod, ambient=float(rng.uniform(*TOD_AMBIENT[tod])),
        road_color=_col(rng, (grey, grey, grey * 0.97), 4),
        sidewalk_color=_grey(rng, float(rng.uniform(120, 175)), 6),
        terrain_color=_col(rng, (60, 110, 85), 12),
        noise=float(rng.uniform(1.0, 4.0) * (2.0 if tod == "night" else 1.0)),
        blur=float(rng.choice([0.0, rng.uniform(0.4, 1.1)])),
        ego_speed=float(rng.uniform(7, 16)), drift_amp=float(rng.uniform(0, 0.35)),
        drift_phase=float(rng.uniform(0, 2 * math.pi)),
        fog_dist=float(rng.uniform(120, 300) if rng.random() < 0.1 else rng.uniform(500, 2500)),
        tint=tuple(1.0 + rng.normal(0, 0.04) for _ in range(3)),
        wear=float(rng.uniform(0, 0.5) if rng.random() < 0.4 else 0.0),
        tracks=bool(rng.random() < 0.5),
    )


# ---------------------------------------------------------------------------------------
# road geometry relative to the ego camera
# ---------------------------------------------------------------------------------------
class RoadFrame:
    """Centre line of the ego lane relative to the camera at one instant (arc length ds >= -60)."""

    def __init__(self, cfg: RoadConfig, s_ego: float, lateral: float) -> None:
        self.ds = np.arange(-60.0, GROUND_FAR + 1.0, 1.0)
        k = cfg.k0 + cfg.k_amp * np.sin(2 * math.pi * (s_ego + self.ds) / cfg.k_period + cfg.k_phase)
        heading = np.cumsum(k) * 1.0
        heading -= np.interp(0.0, self.ds, heading)
        self.heading = np.clip(heading, -0.6, 0.6)
        x = np.cumsum(np.sin(self.heading))
        z = np.cumsum(np.cos(self.heading))
        self.cx = x - np.interp(0.0, self.ds, x) - lateral
        self.cz = z - np.interp(0.0, self.ds, z)
        self.curvature = float(np.interp(0.0, self.ds, k))

    def point(self, ds, lat, y=0.0) -> np.ndarray:
        """World points of arc lengths ds, lateral offsets lat (right +) and heights y -> (N,3)."""
        ds = np.atleast_1d(np.asarray(ds, np.float64))
        lat = np.asarray(lat, np.float64)
        th = np.interp(ds, self.ds, self.heading)
        out = np.empty(ds.shape + (3,))
        out[..., 0] = np.interp(ds, self.ds, self.cx) + lat * np.cos(th)
        out[..., 1] = y
        out[..., 2] = np.interp(ds, self.ds, self.cz) - lat * np.sin(th)
        return out

    def yaw(self, ds: float) -> float:
        return float(np.interp(ds, self.ds, self.heading))


# ---------------------------------------------------------------------------------------
# actors
# ---------------------------------------------------------------------------------------
@dataclass
class Vehicle:
    track_id: int
    kind: str
    lat: float
    ds0: float                 # relative arc length of the near face at t = 0
    v_rel: float               # relative speed [m/s]
    oncoming: bool
    boxes: list
    length: float
    height: float
    lead: bool = False
    lead_period: float = 30.0
    braking: bool = False
    parked: bool = False
    kerb: bool = False         # parked at the kerb (World(parked=True)): stationary, lamps off


@dataclass
class Prop:
    """Static roadside element generated in a chunk."""
    kind: str                  # building | tree | lamp | sign | light | person | crossing_person
    s: float                   # absolute arc length
    lat: float
    params: dict = field(default_factory=dict)
    track_id: int = -1


class World:
    def __init__(self, seed: int, wide: bool = False, parked: bool = False) -> None:
        """wide: the wide world's road surfaces and markings (widen_config) over the base world's scene.
        parked: cars parked along the kerbs (park_config: parking lanes where there is a sidewalk), from their own
        dice; the base world's actors stay, its roadside moves out with a widened shoulder."""
        self.seed = int(seed)
        rng = Dice([self.seed, 1])
        self.cfg = make_config(rng)
        if wide:
            self.cfg = widen_config(self.cfg, Dice([self.seed, 2]))
        self.vehicles = self._make_vehicles(rng)
        self._chunks: dict[int, list[Prop]] = {}
        self._track = [(0.0, 0.0, self.cfg.ego_speed, 0.0)]   # (t, s, v, moving time) every TRACK_DT
        if parked:
            park_rng = Dice([self.seed, 3])
            self.cfg = park_config(self.cfg, park_rng)
            self.vehicles += self._kerb_cars(park_rng)

    # -- ego motion: cruise at ego_speed, stop at red / yellow lights -------------------
    def ego_state(self, t: float) -> tuple[float, float, float]:
        """Ego arc length s, speed v and 'moving time' tau (time spent rolling) at time t.

        Integrated from t = 0 in fixed steps, so the result never depends on query order."""
        while self._track[-1][0] < t:
            self._track.append(self._step(*self._track[-1]))
        k = min(int(t / TRACK_DT), len(self._track) - 2) if t > 0 else 0
        t0, s0, v0, m0 = self._track[k]
        t1, s1, v1, m1 = self._track[k + 1] if len(self._track) > k + 1 else self._step(t0, s0, v0, m0)
        a = (t - t0) / (t1 - t0)
        return s0 + a * (s1 - s0), v0 + a * (v1 - v0), m0 + a * (m1 - m0)

    def _step(self, t: float, s: float, v: float, moving: float) -> tuple[float, float, float, float]:
        cruise = self.cfg.ego_speed
        accel = 1.5 if v < cruise else 0.0
        stop = self._next_stop(s)
        if stop is not None:
            gap, light = stop
            state = light_state(light, t)
            need = v * v / (2.0 * max(gap, 0.05))
            if state in (C.LIGHT_RED, C.LIGHT_YELLOW) and (need <= 4.0 or v < 0.5) and gap > -0.5:
                accel = -need if gap > 0.3 else -v / TRACK_DT
        v_next = min(max(v + accel * TRACK_DT, 0.0), cruise)
        s_next = s + 0.5 * (v + v_next) * TRACK_DT
        return t + TRACK_DT, s_next, v_next, moving + (TRACK_DT if v_next > 0.5 else 0.0)

    def _next_stop(self, s: float) -> tuple[float, Prop] | None:
        """Distance to the stop point of the next signalised crossing within 60 m, and its light."""
        best = None
        for idx in range(int(math.floor(s / CHUNK)), int(math.floor((s + 60.0) / CHUNK)) + 1):
            for p in self.chunk(idx):
                if p.kind == "light" and p.params["side"] > 0:
                    gap = (p.s - 2.0) - 4.0 - s   # light 2 m past the crosswalk; stop 4 m before it
                    if gap > -0.5 and (best is None or gap < best[0]):
                        best = (gap, p)
        return best

    # -- layout helpers ----------------------------------------------------------------
    def lane_boundary(self, j: int) -> float:
        """Lateral offset of lane boundary j (0 = left road edge) from the ego-lane centre."""
        return (j - self.cfg.ego_lane - 0.5) * self.cfg.lane_w

    def lane_centre(self, lane: int) -> float:
        return (lane - self.cfg.ego_lane) * self.cfg.lane_w

    @property
    def road_left(self) -> float:
        return self.lane_boundary(0) - self.cfg.shoulder_l

    @property
    def road_right(self) -> float:
        return self.lane_boundary(self.cfg.n_lanes) + self.cfg.shoulder_r

    def oncoming_lane(self, lane: int) -> bool:
        return self.cfg.bidirectional and lane < self.cfg.n_lanes // 2

    def _make_vehicles(self, rng: Dice) -> list[Vehicle]:
        cfg = self.cfg
        out: list[Vehicle] = []
        tid = 1
        if rng.random() < 0.65:   # lead vehicle in the ego lane that the ego closes in on
            out.append(self._vehicle(rng, tid, cfg.ego_lane, float(rng.uniform(3, 80)), 0.0))
            out[-1].lead = True
            out[-1].lead_period = float(rng.uniform(20, 40))
            tid += 1
        others = [lane for lane in range(cfg.n_lanes) if lane != cfg.ego_lane]  # the ego lane holds the lead only
        for _ in range(int(rng.integers(0, 9)) if others else 0):
            lane = others[rng.integers(len(others))]
            on = self.oncoming_lane(lane)
            v_rel = -(cfg.ego_speed + rng.uniform(6, 15)) if on else float(rng.normal(0, 3))
            out.append(self._vehicle(rng, tid, lane, float(rng.uniform(3, 120)), v_rel))
            tid += 1
        if cfg.urban and cfg.shoulder_r > 1.9:   # parked cars on the right shoulder
            for _ in range(int(rng.integers(0, 4))):
                v = self._vehicle(rng, tid, cfg.n_lanes - 1, float(rng.uniform(4, 90)), -cfg.ego_speed, kind="car")
                v.lat = self.lane_boundary(cfg.n_lanes) + cfg.shoulder_r / 2
                v.parked, v.oncoming = True, False
                out.append(v)
                tid += 1
        return out

    def _kerb_cars(self, rng: Dice) -> list[Vehicle]:
        """Rows of stationary cars along the parking lanes (none across side streets or before crosswalks). On a
        two-way road the left kerb's cars face the other way (parked in their direction of travel)."""
        cfg, out, tid = self.cfg, [], PARKED_TID
        for side, on in ((-1, cfg.parking_l), (1, cfg.parking_r)):
            if not on:
                continue
            kerb = self.road_left if side < 0 else self.road_right
            ds = float(rng.uniform(PARKED_RANGE[0], PARKED_RANGE[0] + 8.0))
            while ds < PARKED_RANGE[1]:
                if rng.random() >= PARKED_FILL:
                    ds += float(rng.uniform(3.0, 8.0))
                    continue
                (w0, w1), (l0, l1), (h0, h1) = M.VEHICLE_DIMS["car"]
                w, length, h = rng.uniform(w0, w1), rng.uniform(l0, l1), rng.uniform(h0, h1)
                paints = M.CAR_PAINTS + M.EXTRA_PAINTS
                paint = _col(rng, paints[int(rng.integers(len(paints)))], 8)
                boxes = M.car(w, length, h, paint, rng, styles=M.PARKED_STYLES)
                lat = kerb - side * (w / 2 + float(rng.uniform(*PARKED_KERB)))
                gap = float(rng.uniform(*PARKED_GAP))
                if not self._must_stay_clear(ds - 1.0, ds + length + 1.0):
                    out.append(Vehicle(tid, "car", lat, ds, -cfg.ego_speed, side < 0 and cfg.bidirectional, boxes,
                                       length, max(b.y1 for b in boxes), parked=True, kerb=True))
                    tid += 1
                ds += length + gap
        return out

    def _must_stay_clear(self, s0: float, s1: float) -> bool:
        """Whether the arc range [s0, s1] (at t = 0) overlaps a side street or the approach to a crosswalk."""
        for idx in range(int(math.floor(s0 / CHUNK)) - 1, int(math.floor(s1 / CHUNK)) + 1):
            for p in self.chunk(idx):
                if p.kind == "cross_street" and s0 < p.s + p.params["width"] + 1.0 and p.s - 1.0 < s1:
                    return True
                if p.kind == "crosswalk" and s0 < p.s + p.params["width"] + 1.0 and p.s - 8.0 < s1:
                    return True
        return False

    def _vehicle(self, rng, tid: int, lane: int, ds0: float, v_rel: float, kind: str | None = None) -> Vehicle:
        kind = kind or str(rng.choice(["car", "bus", "truck"], p=[0.7, 0.12, 0.18]))
        (w0, w1), (l0, l1), (h0, h1) = M.VEHICLE_DIMS[kind]
        w, length, h = rng.uniform(w0, w1), rng.uniform(l0, l1), rng.uniform(h0, h1)
        paints = M.BUS_PAINTS if kind == "bus" else M.CAR_PAINTS
        paint = _col(rng, paints[int(rng.integers(len(paints)))], 8)
        boxes = M.BUILDERS[kind](w, length, h, paint, rng)
        lat = self.lane_centre(lane) + float(rng.normal(0, 0.2))
        return Vehicle(tid, kind, lat, ds0, v_rel, self.oncoming_lane(lane), boxes, length, max(b.y1 for b in boxes),
                       braking=bool(rng.random() < 0.15))

    def chunk(self, idx: int) -> list[Prop]:
        props = self._chunks.get(idx)
        if props is None:
            props = generate_chunk(self, idx)
            self._chunks[idx] = props
        return props

    def forget_chunks_before(self, idx: int) -> None:
        """Drop cached chunks behind the ego (they regenerate identically if ever needed)."""
        for k in [k for k in self._chunks if k < idx]:
            del self._chunks[k]



def light_state(p: Prop, t: float) -> int:
    """The colour a traffic light shows at time t (its cycle: the ego stops for it, the renderer draws it)."""
    if p.params["off"]:
        return C.LIGHT_OFF
    phase = (t + p.params["phase"]) % 20.0
    return C.LIGHT_GREEN if phase < 8.0 else C.LIGHT_YELLOW if phase < 12.0 else C.LIGHT_RED


def generate_chunk(world: World, idx: int) -> list[Prop]:
    """Roadside props of absolute arc range [idx*CHUNK, (idx+1)*CHUNK), deterministic per (seed, idx)."""
    rng = Dice([world.seed, 2, idx + 100_000])
    s0 = idx * CHUNK
    props: list[Prop] = []
    tid = [1000 + (idx + 100_000) * 100]   # track ids unique per chunk

    def next_id() -> int:
        tid[0] += 1
        return tid[0] - 1

    _chunk_buildings_trees(world, rng, s0, props)
    _chunk_lamp_signs(world, rng, s0, props, next_id)
    _chunk_crossing(world, rng, s0, props, next_id)
    _chunk_walkers(world, rng, s0, props, next_id)
    return props


def _side_edges(world: World) -> dict[int, float]:
    """Lateral offset of the outer edge of the sidewalk (or road) on each side."""
    cfg = world.cfg
    return {-1: world.road_left - cfg.sidewalk_l, 1: world.road_right + cfg.sidewalk_r}


def _chunk_buildings_trees(world: World, rng: Dice, s0: float, props: list[Prop]) -> None:
    cfg = world.cfg
    for side, edge in _side_edges(world).items():
        if cfg.urban and rng.random() < 0.85:
            s = s0 + rng.uniform(0, 8)
            while s < s0 + CHUNK:
                length = float(rng.uniform(8, 30))
                props.append(Prop("building", s, edge + side * rng.uniform(0.0, 2.0), {
                    "side": side, "length": min(length, s0 + CHUNK - s + 10), "height": float(rng.uniform(6, 24)),
                    "depth": float(rng.uniform(8, 15)), "style": int(rng.integers(0, 12))}))
                s += length + rng.uniform(0, 6)
        for _ in range(int(rng.integers(0, 3 if cfg.urban else 7))):
            lat = edge + side * rng.uniform(-0.6 if cfg.urban else 0.5, 0.2 if cfg.urban else 9)
            props.append(Prop("tree", s0 + rng.uniform(0, CHUNK), float(lat), {
                "height": float(rng.uniform(4, 11)), "crown": float(rng.uniform(1.5, 3.5)),
                "shade": int(rng.integers(0, 4)), "seed": rng.seed_int()}))


def _chunk_lamp_signs(world: World, rng: Dice, s0: float, props: list[Prop], next_id) -> None:
    if rng.random() < 0.6:
        side = 1 if rng.random() < 0.7 else -1
        lat = world.road_right + 0.4 if side > 0 else world.road_left - 0.4
        props.append(Prop("lamp", s0 + rng.uniform(0, CHUNK), lat, {"side": side, "height": float(rng.uniform(7, 9))}))
    n_signs = rng.choice([0, 1, 1, 2, 2, 3])   # signs are frequent: every sign class needs examples
    for k in range(n_signs):
        side = 1 if rng.random() < 0.8 else -1
        lat = world.road_right + rng.uniform(0.3, 1.2) if side > 0 else world.road_left - rng.uniform(0.3, 1.2)
        props.append(Prop("sign", s0 + (k + rng.uniform(0.1, 0.9)) * CHUNK / max(n_signs, 1), float(lat), {
            "type": int(rng.integers(1, C.NUM_SIGN_TYPES + 1)), "size": float(rng.uniform(0.6, 0.9)),
            "yaw": float(rng.normal(0, 0.12)), "height": float(rng.uniform(1.9, 2.6))}, track_id=next_id()))


def _chunk_crossing(world: World, rng: Dice, s0: float, props: list[Prop], next_id) -> None:
    """Signalised crossing (30 % of chunks): lights (one or both sides), zebra, crossing people."""
    if rng.random() >= 0.3:
        return
    s_stop = s0 + rng.uniform(5, CHUNK - 10)
    state_off = rng.random() < 0.12
    phase = float(rng.uniform(0, 20))
    overhead = bool(rng.random() < 0.4)
    for side in (1, -1) if rng.random() < 0.6 else (1,):
        lat = world.road_right + 0.5 if side > 0 else world.road_left - 0.5
        props.append(Prop("light", s_stop + 2.0, float(lat), {
            "side": side, "off": state_off, "phase": phase, "height": float(rng.uniform(2.6, 3.4)),
            "overhead": overhead and side > 0}, track_id=next_id()))
    props.append(Prop("crosswalk", s_stop, 0.0, {"width": 4.0}))
    if rng.random() < 0.7:   # a side street just past the light, with cross traffic on our red
        c0, width = s_stop + 4.5, float(rng.uniform(7.0, 10.0))
        props.append(Prop("cross_street", c0, 0.0, {"width": width}))
        for k in range(rng.choice([0, 1, 1, 2])):
            v = world._vehicle(rng, next_id(), 0, 0.0, 0.0)
            direction = 1 if k == 0 else -1
            props.append(Prop("cross_vehicle", c0 + width * (0.72 if direction > 0 else 0.28), 0.0,
                              {"vehicle": v, "dir": direction, "phase": phase, "offset": float(rng.uniform(0, 6))},
                              track_id=v.track_id))
    for _ in range(int(rng.integers(0, 4))):
        props.append(Prop("crossing_person", s_stop + rng.uniform(0.5, 3.5), 0.0, _person_params(rng, crossing=True),
                          track_id=next_id()))


def _chunk_walkers(world: World, rng: Dice, s0: float, props: list[Prop], next_id) -> None:
    cfg = world.cfg
    for side in (-1, 1):
        width = cfg.sidewalk_l if side < 0 else cfg.sidewalk_r
        if width <= 0:
            continue
        for _ in range(int(rng.poisson(1.2 if cfg.urban else 0.3))):
            inner = world.road_left if side < 0 else world.road_right
            lat = inner + side * rng.uniform(0.4, max(width - 0.3, 0.5))
            props.append(Prop("person", s0 + rng.uniform(0, CHUNK), float(lat), _person_params(rng, crossing=False),
                              track_id=next_id()))


def _person_params(rng: Dice, crossing: bool) -> dict:
    return {
        "height": float(rng.uniform(1.5, 1.95)),
        "speed": float(rng.uniform(0.8, 1.7)) * (1 if rng.random() < 0.5 else -1),
        "phase": float(rng.uniform(0, 100)), "shirt": _col(rng, M.CAR_PAINTS[int(rng.integers(len(M.CAR_PAINTS)))], 30),
        "pants": _col(rng, (60, 50, 45), 25),
        "skin": _col(rng, [(150, 175, 225), (110, 140, 190), (70, 95, 140), (45, 60, 95)][int(rng.integers(4))], 6),
        "standing": bool(rng.random() < 0.25), "crossing": crossing,
    }
