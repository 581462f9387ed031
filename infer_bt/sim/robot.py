"""`SimRobot`: the simulator behind the `Robot` interface — the embedded default robot."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..robot import CONTROL_DT, Observation
from .failures import FailureEvent, FailureSchedule
from .kinematics import Limits, UnicycleState, integrate, step_velocity
from .pedestrians import Crowd, nominal_crowd, stops_in_path
from .realism import PedestrianModel
from .render import CameraRig
from .renderers import make_renderer
from .spec import FailureSpec, WorldSpec
from .world import PEDESTRIAN_RADIUS, ROBOT_RADIUS, World, build_world

SUBSTEPS = 4  # collision checks per control period (0.025 s at 1 m/s = 2.5 cm of travel)


@dataclass
class Collision:
    t_s: float
    kind: str
    xy: tuple[float, float]


DEPTH_CELL = 8  # pixels per side of a depth-label cell: 64×48 cameras give the encoder's 8×6 grid


def pooled_inverse_depth(depth: np.ndarray, cell: int = DEPTH_CELL, cap: float = 2.0) -> np.ndarray:
    """``[C, H, W]`` depth (m) → mean inverse depth per ``cell × cell`` block ``float16 [C, H/cell, W/cell]``, capped
    at ``cap`` m⁻¹ (2: 0.5 m): the proximity label an encoder can be taught beside the action
    (``PolicyConfig.depth_weight``)."""
    c, h, w = depth.shape
    inv = np.minimum(1.0 / np.maximum(depth, 1e-3), cap)
    return inv[:, : h - h % cell, : w - w % cell].reshape(c, h // cell, cell, w // cell, cell).mean((2, 4)).astype(np.float16)


class SimRobot:
    """A unicycle robot with forward cameras (three, or one) in a procedurally built world.

    One ``command()`` / ``stop()`` call advances the simulation by one control period (see `infer_bt.robot`).
    A collision stops the robot where it last was collision-free and latches: later commands do nothing.

    Args:
        world: a `WorldSpec`, or an already built `World` (copied state is not shared between robots).
        seed: fixes the world layout, pedestrians and seeded failure parameters.
        failures: failures to inject.
        rig: camera configuration.
        render: False skips rendering (images are all zero) for fast expert-only runs.
        renderer: ``compiled`` (the default: `CompiledRenderer`) or ``numpy`` (the reference `Renderer`); the
            images are the same bytes.
        pedestrians: False leaves the world without nominal pedestrians.
        start_s: route distance to start at.
        depth_labels: also put each frame's pooled inverse depth in ``Observation.extras["inv_depth"]`` (for
            `collect --depth`; None otherwise, so missions do not pay for it).
        pedestrian_model: how pedestrians walk in, linger and stop (`sim.realism.PedestrianModel`; None: as
            scripted, the ideal world's).
    """

    def __init__(
        self,
        world: WorldSpec | World,
        seed: int = 0,
        failures: list[FailureSpec] | None = None,
        rig: CameraRig | None = None,
        limits: Limits | None = None,
        render: bool = True,
        pedestrians: bool = True,
        start_s: float = 0.0,
        depth_labels: bool = False,
        renderer: str = "compiled",
        pedestrian_model: PedestrianModel | None = None,
    ):
        self.world = world if isinstance(world, World) else build_world(world, seed)
        self._spec = None if isinstance(world, World) else world  # for the goal views' world, without failures
        self._goal_renderer = None
        self.seed = seed
        self.depth_labels = depth_labels
        self.rig = rig or CameraRig()
        self.limits = limits or Limits()
        self.render_enabled = render
        self.renderer = make_renderer(self.world, self.rig, renderer) if render else None
        self.renderer_kind = renderer
        route = self.world.route
        self.crowd = nominal_crowd(route, self.world.style, np.random.default_rng([seed, 2])) if pedestrians else Crowd()
        if pedestrian_model is not None and pedestrian_model.nominal_stop_p > 0:
            stops_in_path(self.crowd, pedestrian_model, np.random.default_rng([seed, 24]))
        self.failures = FailureSchedule(list(failures or []), self.world, seed, pedestrian_model)
        self.state = UnicycleState(pose=route.pose_at(start_s))
        self.t = 0.0
        self.ticks = 0
        self.idx, self.s, self.lateral = route.project(self.state.pose[:2])
        self.distance_m = 0.0
        self.collision: Collision | None = None
        self.help_reason: str | None = None
        self.last_command = (0.0, 0.0)
        self.nominal_clearance_m = np.inf  # closest approach of any nominal pedestrian so far
        self._new_events: list[FailureEvent] = []
        self._apply_failures()

    # --- Robot interface ------------------------------------------------------------------------------------
    def observe(self) -> Observation:
        pose = self.state.pose.copy()
        inv_depth = None
        if self.renderer is not None:
            dynamic = self.crowd.dynamic(pose[:2])
            if self.depth_labels:
                images, depth = self.renderer.render_with_depth(pose, dynamic)
                inv_depth = pooled_inverse_depth(depth)
            else:
                images = self.renderer.render(pose, dynamic)
            for cam in self.failures.black:  # a one-camera rig's camera is every camera a blackout names
                images[min(cam, len(images) - 1)] = 0
        else:
            images = np.zeros((self.rig.cameras, self.rig.height, self.rig.width, 3), np.uint8)
        d_close, _ = self.crowd.nearest(pose[:2])
        return Observation(
            images=images,
            pose=pose,
            t=self.t,
            extras={
                "s": self.s,
                "lateral": self.lateral,
                "collision": self.collision.kind if self.collision else None,
                "nearest_pedestrian_m": d_close,
                "goal_feasible": self.failures.goal_feasible,
                "black_cameras": sorted(self.failures.black),
                "inv_depth": inv_depth,
            },
        )

    def command(self, v: float, omega: float) -> None:
        self._step(v, omega, hard_stop=False)

    def stop(self) -> None:
        self._step(0.0, 0.0, hard_stop=True)

    def request_help(self, reason: str) -> None:
        self.help_reason = reason
        self.stop()

    # --- goal views (for goal-conditioned policies) -----------------------------------------------------------
    def goal_view(self, pose: np.ndarray) -> np.ndarray:
        """The cameras' view from ``pose`` of the static world as it is without the mission's failures, and without
        pedestrians: a goal image ``[3, H, W, 3]``. A route's goal views are recorded before the run, so clutter or a
        barrier placed on it is not in them. (A robot built on a ready `World` renders that world as it is.)"""
        from .render import Dynamic

        if self.renderer is None:
            return np.zeros((self.rig.cameras, self.rig.height, self.rig.width, 3), np.uint8)
        if self._goal_renderer is None:
            nominal = self._spec is not None and self.failures.placed
            self._goal_renderer = (make_renderer(build_world(self._spec, self.seed), self.rig, self.renderer_kind)
                                   if nominal else self.renderer)
        return self._goal_renderer.render(np.asarray(pose, float), Dynamic.empty())

    def route_goal_views(self, every_m: float, start_m: float = 0.0,
                         end_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A goal chain GNM/ViNT style: views from poses on the centreline, facing along the route, every ``every_m``
        after ``start_m`` up to ``end_m`` (default: the route's end), which is always the last; returns (images
        ``[G, 3, H, W, 3]`` uint8, their route progress ``[G]``)."""
        route = self.world.route
        end = route.length if end_m is None else min(end_m, route.length)
        s = np.arange(start_m + every_m, end + 1e-6, every_m)
        if len(s) == 0 or s[-1] < end - 1e-6:
            s = np.append(s, end)
        return np.stack([self.goal_view(route.pose_at(float(si))) for si in s]), s.astype(np.float32)

    def infeasible_goal_view(self) -> np.ndarray | None:
        """The goal an ``infeasible_goal`` failure hands the policy (a view from beyond the wall), once it has
        taken effect; None before."""
        p = self.failures.infeasible_pose
        return None if p is None else self.goal_view(p)

    # --- simulation -----------------------------------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        return self.state.pose

    def pedestrian_states(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(p.pos, p.vel) for p in self.crowd.visible if p.started or p.kind != "close"]

    def pop_failure_events(self) -> list[FailureEvent]:
        ev, self._new_events = self._new_events, []
        return ev

    def _step(self, v_cmd: float, omega_cmd: float, hard_stop: bool) -> None:
        dt = CONTROL_DT
        if self.collision is not None or hard_stop:
            self.state.v, self.state.omega = 0.0, 0.0
            self.last_command = (0.0, 0.0)
        else:
            self.last_command = self.limits.clamp(v_cmd, omega_cmd)
            self.state.v, self.state.omega = step_velocity(self.state, v_cmd, omega_cmd, dt, self.limits)
        if self.collision is None and (self.state.v != 0.0 or self.state.omega != 0.0):
            sub = dt / SUBSTEPS
            # nothing within reach of this tick's travel (an arc of |v|·dt): no substep can touch anything, so skip
            # their checks — the same outcome for a quarter of the collision tests on open ground
            clear = self._clear_within(self.state.pose[:2], abs(self.state.v) * dt)
            for _ in range(SUBSTEPS):
                nxt = integrate(self.state.pose, self.state.v, self.state.omega, sub)
                kind = None if clear else self._hit(nxt[:2])
                if kind is not None:
                    self._collide(kind)
                    break
                self.distance_m += math.hypot(nxt[0] - self.state.pose[0], nxt[1] - self.state.pose[1])
                self.state.pose = nxt
        self.crowd.update(dt, self.state.pose[:2], self.s)
        if self.collision is None:
            kind = self._hit_pedestrian(self.state.pose[:2])
            if kind is not None:
                self._collide(kind)
        self.t = round(self.t + dt, 6)
        self.ticks += 1
        self.idx, self.s, self.lateral = self.world.route.project(self.state.pose[:2], self.idx)
        self._apply_failures()
        d_nom, _ = self.crowd.nearest(self.state.pose[:2], kinds=("crossing", "ahead", "oncoming"))
        self.nominal_clearance_m = min(self.nominal_clearance_m, d_nom)

    def _apply_failures(self) -> None:
        self._new_events += self.failures.update(self.t, self.s, self.state.pose, self.crowd, self.state.v)

    def _clear_within(self, xy: np.ndarray, travel: float) -> bool:
        """True when no static obstacle or pedestrian is within ``travel`` of touching the robot disc at ``xy``."""
        margin = travel + 1e-6
        return (self.world.collision(xy, ROBOT_RADIUS + margin) is None
                and self.crowd.nearest(xy)[0] >= ROBOT_RADIUS + PEDESTRIAN_RADIUS + margin)

    def _hit(self, xy: np.ndarray) -> str | None:
        kind = self.world.collision(xy, ROBOT_RADIUS)
        if kind is not None:
            return kind.name.lower()
        return self._hit_pedestrian(xy)

    def _hit_pedestrian(self, xy: np.ndarray) -> str | None:
        d, _ = self.crowd.nearest(xy)
        return "pedestrian" if d < ROBOT_RADIUS + PEDESTRIAN_RADIUS else None

    def _collide(self, kind: str) -> None:
        self.collision = Collision(self.t, kind, (float(self.state.pose[0]), float(self.state.pose[1])))
        self.state.v, self.state.omega = 0.0, 0.0
