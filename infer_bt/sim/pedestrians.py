"""Pedestrians: scripted walkers that cross the path, walk ahead on it, or pass it — and the close-range one.

Nominal pedestrians are generated from the world seed and keep their distance: the expert slows and waits for
them, and a walker heading straight at the robot pauses. Together these keep every nominal pedestrian at least
`NOMINAL_CLEARANCE_M` from the robot (checked in tests), so close range is out of distribution by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .render import Dynamic
from .route import Route
from .style import Style

NOMINAL_CLEARANCE_M = 2.0  # centre-to-centre, robot to any nominal pedestrian
YIELD_M = 2.1


@dataclass
class Pedestrian:
    """One walker following waypoints once the robot's route progress reaches ``trigger_s``.

    Attributes:
        kind: ``crossing`` | ``ahead`` | ``oncoming`` | ``close`` (the injected failure).
        linger_s: time to stand before walking on toward waypoint ``linger_at`` (0: where it starts; the close-range
            one lingers, and a nominal walker may stop in the path).
        stay_until_s: it also stands until the robot's route progress passes this (the robot has gone round it).
        keep_off_m: it does not step nearer to the robot than this, centre to centre (0: it walks on regardless; a
            person who walks in beside a robot does not then walk into it).
        vanish: disappear after the last waypoint (through a door, out of view) instead of standing there.
    """

    kind: str
    pos: np.ndarray
    waypoints: list[np.ndarray]
    speed: float
    colours: np.ndarray  # (3, 3): trousers, shirt, skin
    height: float = 1.75
    trigger_s: float = -np.inf
    linger_s: float = 0.0
    linger_at: int = 0
    stay_until_s: float = -np.inf
    keep_off_m: float = 0.0
    vanish: bool = True
    yields: bool = True
    wp: int = 0
    started: bool = False
    done: bool = False
    vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    facing: np.ndarray | None = None  # unit vector; defaults to toward the first waypoint
    walked: float = 0.0  # metres, drives the leg swing

    def __post_init__(self) -> None:
        if self.facing is None:
            d = (self.waypoints[0] - self.pos) if self.waypoints else np.array([1.0, 0.0])
            n = np.linalg.norm(d)
            self.facing = d / n if n > 1e-9 else np.array([1.0, 0.0])

    def parts(self) -> list[tuple[np.ndarray, float, tuple[float, float], np.ndarray, tuple[float, float]]]:
        """Cylinders to draw: two legs (swinging while walking), torso, head — (centre, radius, z, colours, splits)."""
        f = self.facing
        side = np.array([-f[1], f[0]])
        swing = 0.12 * np.sin(self.walked * 2 * np.pi / 1.2)
        trousers, shirt, skin = self.colours
        legs = [(self.pos + side * s * 0.1 + f * s * swing, 0.075, (0.0, 0.86), np.array([trousers] * 3), (1e6, 1e6))
                for s in (-1.0, 1.0)]
        torso = (self.pos, 0.2, (0.82, self.height - 0.24), np.array([shirt] * 3), (1e6, 1e6))
        head = (self.pos + f * 0.02, 0.11, (self.height - 0.26, self.height), np.array([skin] * 3), (1e6, 1e6))
        return [*legs, torso, head]

    def update(self, dt: float, robot_xy: np.ndarray, robot_s: float) -> None:
        self.vel = np.zeros(2)
        if self.done:
            return
        if not self.started:
            if robot_s < self.trigger_s:
                return
            self.started = True
        if self.wp == self.linger_at and (self.linger_s > 0.0 or robot_s < self.stay_until_s):
            self.linger_s -= dt
            return
        if self.wp >= len(self.waypoints):
            self.done = self.vanish
            return
        target = self.waypoints[self.wp]
        delta = target - self.pos
        dist = float(np.linalg.norm(delta))
        if dist < 1e-6:
            self.wp += 1
            return
        heading = delta / dist
        to_robot = robot_xy - self.pos
        d_robot = float(np.linalg.norm(to_robot))
        if self.yields and d_robot < YIELD_M and heading @ to_robot > np.cos(np.deg2rad(45.0)) * d_robot:
            return  # heading straight at the robot: wait for it to pass
        step = min(dist, self.speed * dt)
        if self.keep_off_m > 0 and d_robot - step < self.keep_off_m and \
                float(np.linalg.norm(robot_xy - (self.pos + heading * step))) < min(d_robot, self.keep_off_m):
            return  # the step would bring it into the robot's way: it waits
        self.pos = self.pos + heading * step
        self.vel = heading * self.speed
        self.facing = heading
        self.walked += step
        if step >= dist - 1e-9:
            self.wp += 1


class Crowd:
    """All pedestrians of a run."""

    def __init__(self, pedestrians: list[Pedestrian] | None = None):
        self.pedestrians: list[Pedestrian] = pedestrians or []

    def add(self, p: Pedestrian) -> None:
        self.pedestrians.append(p)

    @property
    def visible(self) -> list[Pedestrian]:
        return [p for p in self.pedestrians if not p.done]

    def update(self, dt: float, robot_xy: np.ndarray, robot_s: float) -> None:
        for p in self.pedestrians:
            p.update(dt, robot_xy, robot_s)

    def dynamic(self, near: np.ndarray, radius: float = 28.0) -> Dynamic:
        parts = [q for p in self.visible if np.linalg.norm(p.pos - near) < radius for q in p.parts()]
        if not parts:
            return Dynamic.empty()
        return Dynamic(
            c=np.array([q[0] for q in parts]),
            r=np.array([q[1] for q in parts]),
            z=np.array([q[2] for q in parts]),
            col=np.array([q[3] for q in parts], np.float32),
            split=np.array([q[4] for q in parts]),
        )

    def nearest(self, xy: np.ndarray, kinds: tuple[str, ...] | None = None) -> tuple[float, Pedestrian | None]:
        best, who = np.inf, None
        for p in self.visible:
            if kinds is not None and p.kind not in kinds:
                continue
            d = math.hypot(p.pos[0] - xy[0], p.pos[1] - xy[1])
            if d < best:
                best, who = d, p
        return best, who


def _colours(style: Style, rng: np.random.Generator) -> np.ndarray:
    return np.array(
        [
            style.trousers[rng.integers(len(style.trousers))],
            style.shirts[rng.integers(len(style.shirts))],
            style.skin[rng.integers(len(style.skin))],
        ],
        np.float32,
    )


def _along(route: Route, s0: float, s1: float, lateral: float) -> list[np.ndarray]:
    n = max(2, int(abs(s1 - s0)) + 1)
    return [route.pose_at(s, lateral)[:2] for s in np.linspace(s0, s1, n)]


def nominal_crowd(route: Route, style: Style, rng: np.random.Generator) -> Crowd:
    """Seeded nominal encounters along the route (never at close range)."""
    crowd = Crowd()
    for k, spec in enumerate(route.segments):
        s0, s1 = route.bounds[k]
        count = int(rng.poisson(spec.pedestrians_per_100m * (s1 - s0) / 100.0))
        if count == 0 or s1 - s0 < 12.0:
            continue
        spots = np.sort(rng.uniform(s0 + 6.0, s1 - 4.0, count))
        spots = spots[np.concatenate([[True], np.diff(spots) > 8.0])]
        open_area = spec.kind != "corridor"
        for s in spots:
            w = route.half_width[route.index_at(s)]
            edge = min(w - 0.3, 5.0)
            kinds = ["crossing", "ahead", "oncoming"] if open_area else ["crossing", "ahead"]
            kind = str(rng.choice(kinds, p=[0.4, 0.3, 0.3] if open_area else [0.5, 0.5]))
            side = float(rng.choice([-1.0, 1.0]))
            colours = _colours(style, rng)
            height = float(rng.uniform(1.6, 1.85))
            if kind == "crossing":
                start = route.pose_at(s, side * edge)[:2]
                end = route.pose_at(s, -side * edge)[:2]
                # timed so the robot reaches the crossing while the walker is on the path: it has to wait
                lead = 4.5 if not open_area else 7.0
                crowd.add(Pedestrian(kind, start, [end], float(rng.uniform(1.0, 1.4)), colours, height, s - lead))
            elif kind == "ahead":
                length = float(rng.uniform(8.0, 15.0))
                lane = float(rng.uniform(-0.15, 0.15))
                wps = _along(route, s, min(s + length, s1), lane)
                wps.append(route.pose_at(min(s + length, s1) + 2.0, side * edge)[:2])
                crowd.add(Pedestrian(kind, wps[0], wps[1:], float(rng.uniform(0.5, 0.7)), colours, height, s - 9.0))
            else:
                lateral = side * float(rng.uniform(2.8, 4.0))
                far = min(s + 20.0, s1)
                wps = _along(route, far, max(far - 30.0, s0), lateral)
                crowd.add(Pedestrian(kind, wps[0], wps[1:], float(rng.uniform(0.9, 1.2)), colours, height, s - 10.0))
    return crowd


def close_pedestrian(
    pose: np.ndarray, side: str, distance: float, bearing_deg: float, linger_s: float, style: Style, rng: np.random.Generator,
    walk_in: "WalkIn | None" = None, stay_until_s: float = -np.inf,
) -> Pedestrian:
    """The NF3 failure: a pedestrian at ``distance`` (centre to centre) at ``bearing_deg`` to one side.

    It stands for ``linger_s``, then walks away sideways, out of the path, and vanishes. With ``walk_in`` it first
    walks there from out of view, timed to arrive as the robot, driving on, has the pedestrian at that distance and
    bearing. It stands until the robot's route progress passes ``stay_until_s`` too (the robot has gone round it).
    """
    sign = 1.0 if side == "left" else -1.0
    heading = np.array([np.cos(pose[2]), np.sin(pose[2])])
    away = np.array([-np.sin(pose[2]), np.cos(pose[2])]) * sign
    ahead = heading * (walk_in.robot_speed * walk_in.walk_m / walk_in.speed if walk_in is not None else 0.0)
    a = pose[2] + sign * np.deg2rad(bearing_deg)
    pos = pose[:2] + ahead + distance * np.array([np.cos(a), np.sin(a)])
    colours, height = _colours(style, rng), float(rng.uniform(1.65, 1.85))
    toward_robot = (pose[:2] - pos) / max(np.linalg.norm(pose[:2] - pos), 1e-9)
    if walk_in is None:
        return Pedestrian("close", pos, [pos + away * 4.0], 1.0, colours, height,
                          linger_s=linger_s, stay_until_s=stay_until_s, vanish=True, yields=False, started=True,
                          facing=toward_robot)
    aside = min(walk_in.walk_m * np.cos(np.deg2rad(WALK_IN_BACK_DEG)), max(walk_in.room_m, 0.0))
    behind = np.sqrt(max(walk_in.walk_m**2 - aside**2, 0.0))
    start = pos + away * aside - heading * behind
    return Pedestrian("close", start, [pos, pos + away * 4.0], walk_in.speed, colours, height, linger_s=linger_s,
                      linger_at=1, stay_until_s=stay_until_s, keep_off_m=WALK_IN_KEEP_OFF_M, vanish=True, yields=False, started=True)


WALK_IN_BACK_DEG = 45.0  # the walk in starts this far behind the side: out of the side camera's view (±70°)
WALK_IN_KEEP_OFF_M = 0.5  # a walker-in keeps this far from the robot's centre (contact is at 0.44 m)


@dataclass(frozen=True)
class WalkIn:
    """How the close pedestrian walks in (`PedestrianModel.approach`).

    Attributes:
        speed: its walking speed, m/s.
        robot_speed: the robot's speed when it set off (its arrival is timed by it).
        walk_m: how far it walks in.
        room_m: how far out to the side there is room to start (the tube's edge).
    """

    speed: float
    robot_speed: float
    walk_m: float = 3.5
    room_m: float = 3.0


def stops_in_path(crowd: Crowd, model, rng: np.random.Generator) -> None:
    """Some nominal walkers ahead stop in the path for a while (``model``: a `PedestrianModel`): each with chance
    ``nominal_stop_p``, halfway along its walk, for a time drawn in ``nominal_stop_s``."""
    for p in crowd.pedestrians:
        if p.kind != "ahead" or len(p.waypoints) < 3:
            continue
        if rng.random() < model.nominal_stop_p:
            p.linger_at = len(p.waypoints) // 2
            p.linger_s = float(rng.uniform(*model.nominal_stop_s))
