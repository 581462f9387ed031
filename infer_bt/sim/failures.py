"""Failure injectors, one per failure type in the paper, scheduled by route distance or by time.

=================  ===============================================  ==============
type               effect                                           recoverable
=================  ===============================================  ==============
sensor_failure     the chosen cameras return black frames from then on   no
dead_end           a barrier across the whole tube: no way on            no
local_minimum      clutter on the path, open on one side                 yes (back up, turn, go on)
dynamic_obstacle   a pedestrian steps in 0.5-1.5 m away on one side      yes (move away, go on)
infeasible_goal    the goal view is of a stretch already passed         no
                   (``goal: passed``), or from beyond the tube's wall
                   (``beyond_wall``; for goal-conditioned policies)
=================  ===============================================  ==============
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .pedestrians import Crowd, WalkIn, close_pedestrian
from .spec import FailureSpec
from .style import BARRIER_COLOURS
from .world import PEDESTRIAN_RADIUS, ROBOT_RADIUS, Kind, World

BARRIER_HEIGHT = 1.1
# local-minimum clutter, in route coordinates relative to its site: (ds, lateral offset toward its side, length, width, height)
LOCAL_MINIMUM_BOXES = ((0.0, 0.38, 0.5, 0.56, 0.7), (0.45, 0.6, 0.4, 0.5, 0.9))


@dataclass
class FailureEvent:
    """A failure that has taken effect: what the run summary lists under ``failures``."""

    type: str
    t_s: float
    side: str | None
    at_m: float

    def as_dict(self) -> dict:
        return {"type": self.type, "t_s": round(self.t_s, 2), "side": self.side, "at_m": round(self.at_m, 2)}


def place_dead_end(world: World, s: float) -> None:
    """A barrier across the tube at route distance ``s``; it overlaps the walls so no gap is left."""
    route = world.route
    w = route.half_width[route.index_at(s)] + 0.15
    a = route.pose_at(s, w)[:2]
    b = route.pose_at(s, -w)[:2]
    world.add_segments(a, b, (0.0, BARRIER_HEIGHT), BARRIER_COLOURS, (0.35, 0.75), Kind.BARRIER)
    world.sites.append({"type": "dead_end", "at_m": float(s), "xy": ((a + b) / 2).tolist(), "side": None})


def place_local_minimum(world: World, s: float, side: str) -> None:
    """Clutter blocking the path centre with a gap on the other side (a backtrack and a turn get round it)."""
    route = world.route
    sign = 1.0 if side == "left" else -1.0
    for ds, off, length, width, height in LOCAL_MINIMUM_BOXES:
        x, y, h = route.pose_at(s + ds, sign * off)
        world.add_box(x, y, length, width, h, height, BARRIER_COLOURS[0], Kind.FAILURE_CLUTTER,
                      colours=(BARRIER_COLOURS[1], BARRIER_COLOURS[0], BARRIER_COLOURS[0]))
    world.sites.append({"type": "local_minimum", "at_m": float(s), "xy": route.pose_at(s)[:2].tolist(), "side": side})


INFEASIBLE_AHEAD_M = 3.0  # beyond_wall: the infeasible goal is taken this far ahead along the route ...
INFEASIBLE_BEYOND_M = 1.5  # ... and this far beyond the tube's edge on the failure's side, facing along the route
INFEASIBLE_PASSED_M = 5.0  # passed: this far back along the route, on the centreline, facing along it


def infeasible_goal_pose(world: World, s: float, side: str, goal: str = "beyond_wall") -> np.ndarray:
    """Where the infeasible goal's view is taken. ``passed``: a stretch of the route the robot has driven, facing
    along it, `INFEASIBLE_PASSED_M` back (from the route's start at the least): a real place in the same world, which
    looks like the route because it is the route, and lies behind the leg, not on it. ``beyond_wall``: beyond the
    wall (or the hedge) on ``side``, a few metres ahead: open ground outside the world, unlike anything on the
    route."""
    route = world.route
    if goal == "passed":
        return route.pose_at(max(s - INFEASIBLE_PASSED_M, 0.0))
    at = min(s + INFEASIBLE_AHEAD_M, route.length)
    sign = 1.0 if side == "left" else -1.0
    return route.pose_at(at, sign * (route.half_width[route.index_at(at)] + INFEASIBLE_BEYOND_M))


class FailureSchedule:
    """Applies a mission's failures to a running simulation.

    Static failures given by ``at_m`` are placed when the schedule is built; their event is recorded when the
    robot comes within ``ahead_m`` of the site. Everything else takes effect when its trigger is reached.
    """

    def __init__(self, specs: list[FailureSpec], world: World, seed: int, pedestrian_model=None):
        self.world = world
        self.rng = np.random.default_rng([seed, 3])
        self.pedestrian_model = pedestrian_model  # a `PedestrianModel` (None: the scripted close pedestrian)
        self.walk_rng = np.random.default_rng([seed, 25])  # its draws: the ideal world's stay the same
        self.pending: list[FailureSpec] = []
        self.static_sites: list[tuple[FailureSpec, float, str | None]] = []
        self.events: list[FailureEvent] = []
        self.black: set[int] = set()
        self.goal_feasible = True
        self.infeasible_pose: np.ndarray | None = None  # where the infeasible goal view is taken from
        self.sides: dict[int, str] = {}
        self._specs = list(specs)
        for spec in specs:
            side = spec.side or str(self.rng.choice(["left", "right"]))
            self.sides[id(spec)] = side
            if spec.type in ("dead_end", "local_minimum") and spec.at_m is not None:
                self._place(spec, spec.at_m, side)
                self.static_sites.append((spec, spec.at_m, side))
            else:
                self.pending.append(spec)

    @property
    def placed(self) -> bool:
        """Has any failure put geometry in the world (now, or scheduled to)?"""
        return any(f.type in ("dead_end", "local_minimum") for f in self._specs)

    def _place(self, spec: FailureSpec, s: float, side: str) -> None:
        if spec.type == "dead_end":
            place_dead_end(self.world, s)
        else:
            place_local_minimum(self.world, s, side)

    def _step_in(self, spec: FailureSpec, speed: float) -> tuple[float, float]:
        """Where the close pedestrian steps in: the mission's distance and bearing, or seeded draws (0.5-1.5 m,
        30-60°) — drawn again while the robot, driving straight on at ``speed``, would touch it within
        ``spec.reaction_s`` (0 by default, the paper's protocol: any draw). Why a mission may want it: no platform
        stops from 0.7 m/s in less than 0.47 s at 1.5 m/s², so a pedestrian who appears 0.1 s from contact tests
        nothing the executive can do."""
        reach = ROBOT_RADIUS + PEDESTRIAN_RADIUS
        for _ in range(100):
            distance = spec.distance_m if spec.distance_m is not None else float(self.rng.uniform(0.5, 1.5))
            bearing = spec.bearing_deg if spec.bearing_deg is not None else float(self.rng.uniform(30.0, 60.0))
            ahead, aside = distance * np.cos(np.radians(bearing)), distance * np.sin(np.radians(bearing))
            if aside >= reach or (spec.distance_m is not None and spec.bearing_deg is not None):
                break
            gap = ahead - np.sqrt(reach**2 - aside**2)  # straight-line travel to contact
            if gap > max(speed, 0.0) * spec.reaction_s:
                break
        return distance, bearing

    def _walk_in(self, spec: FailureSpec, s: float, pose: np.ndarray, side: str, distance: float, bearing: float,
                 speed: float) -> tuple[float, WalkIn | None, float]:
        """The close pedestrian's linger (drawn around ``spec.linger_s`` when the model spreads it), its walk in
        (None: it appears in place) and the route progress it stays until (-inf: it leaves after its linger)."""
        m = self.pedestrian_model
        if m is None:
            return spec.linger_s, None, -np.inf
        linger = spec.linger_s * float(np.exp(m.linger_spread * self.walk_rng.standard_normal())) \
            if m.linger_spread > 0 else spec.linger_s
        stays = m.stay_p > 0 and bool(self.walk_rng.random() < m.stay_p)
        robot_speed = max(speed, 0.0)
        walk = WalkIn(m.approach_speed_m_s, robot_speed)
        ahead = (robot_speed * walk.walk_m / walk.speed if m.approach else 0.0) + distance * np.cos(np.radians(bearing))
        stay = s + ahead + 1.0 if stays else -np.inf
        if not m.approach:
            return linger, None, stay
        route = self.world.route
        k = route.index_at(s + ahead)
        _, _, lateral = route.project(pose[:2])
        sign = 1.0 if side == "left" else -1.0
        room = float(route.half_width[k]) - 0.3 - sign * lateral - distance * np.sin(np.radians(bearing))
        return linger, WalkIn(walk.speed, robot_speed, room_m=room), stay

    def update(self, t: float, s: float, pose: np.ndarray, crowd: Crowd, speed: float = 0.0) -> list[FailureEvent]:
        """Trigger what is due at time ``t``, route progress ``s`` (the robot at ``pose``, driving at ``speed``);
        returns the new events."""
        new: list[FailureEvent] = []
        for spec, at, side in list(self.static_sites):
            if s >= at - spec.ahead_m:
                self.static_sites.remove((spec, at, side))
                new.append(FailureEvent(spec.type, t, side if spec.type == "local_minimum" else None, at))
        for spec in list(self.pending):
            due = (spec.t_s is not None and t >= spec.t_s) or (spec.at_m is not None and s >= spec.at_m)
            if not due:
                continue
            self.pending.remove(spec)
            side = self.sides[id(spec)]
            event_side: str | None = None
            at = s
            if spec.type == "sensor_failure":
                self.black |= set(spec.cameras)
            elif spec.type in ("dead_end", "local_minimum"):
                at = s + spec.ahead_m
                self._place(spec, at, side)
                event_side = side if spec.type == "local_minimum" else None
            elif spec.type == "dynamic_obstacle":
                distance, bearing = self._step_in(spec, speed)
                linger, walk_in, stay = self._walk_in(spec, s, pose, side, distance, bearing, speed)
                crowd.add(close_pedestrian(pose, side, distance, bearing, linger, self.world.style, self.rng, walk_in,
                                           stay))
                event_side = side
            elif spec.type == "infeasible_goal":
                self.goal_feasible = False
                self.infeasible_pose = infeasible_goal_pose(self.world, s, side, spec.goal)
                event_side = side
            new.append(FailureEvent(spec.type, t, event_side, at))
        self.events += new
        return new
