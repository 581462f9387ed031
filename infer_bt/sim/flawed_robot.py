"""`FlawedRobot`: the simulator with a real robot's flaws (`sim.realism`) between it and the executive.

The world, its physics and its ground truth are `SimRobot`'s: ``pose``, ``collision`` and the failure events stay
true, for evaluation. What the executive gets through the `Robot` interface is what a robot has: images with read
and shot noise, a wandering gain, motion blur, latency and dropped frames; a pose integrated from the true motion with
the odometry's scale error, heading bias and random walk; optionally a localiser's pose in the route's frame; and a
base that follows its commands through dead time and a first-order lag.

Each flaw draws from its own seeded stream, so one seed gives one run, and turning one flaw off leaves the others'
draws unchanged.
"""

from __future__ import annotations

import math
from collections import deque

import cv2
import numpy as np

from ..robot import CONTROL_DT, Observation
from .realism import CameraModel, LocalisationModel, OdometryModel, RealismSpec, RouteKnowledge
from .robot import SimRobot
from .route import Route

TYPICAL_DEPTH_M = 2.0  # forward motion blurs the image by its flow at about this depth
LOCALISER_TAU_S = 10.0  # a localiser's error wanders this slowly


def _wrap(a: float) -> float:
    return math.remainder(a, math.tau)


class CameraFlaws:
    """Noise, gain wander, motion blur, latency and dropped frames, applied to each rendered set of images.

    Args:
        model: the camera part of the realism spec.
        focal_px: the cameras' focal length in pixels (for the blur's length).
        rng: this model's stream.
        cameras: how many cameras the rig has (each its own gain and drops).
    """

    def __init__(self, model: CameraModel, focal_px: float, rng: np.random.Generator, cameras: int = 3):
        self.m, self.focal, self.rng = model, focal_px, rng
        self.cameras = cameras
        self.log_gain = np.zeros(cameras)
        self.queue: deque[np.ndarray] = deque()
        self.shown: np.ndarray | None = None  # the frames the robot reported last

    def __call__(self, images: np.ndarray, v: float, omega: float) -> np.ndarray:
        """Images ``[C, H, W, 3]`` uint8 as rendered now → the images the robot reports now."""
        m = self.m
        frames = images.astype(np.float32)
        if m.exposure_s > 0:
            frames = np.stack([self._blur(f, v, omega) for f in frames])
        if m.gain_drift > 0:
            keep = math.exp(-CONTROL_DT / m.gain_tau_s)
            self.log_gain = self.log_gain * keep + m.gain_drift * math.sqrt(1 - keep**2) * self.rng.standard_normal(self.cameras)
            frames *= np.exp(self.log_gain)[:, None, None, None]
        if m.read_noise > 0 or m.shot_noise > 0:
            sigma = np.sqrt(m.read_noise**2 + m.shot_noise * np.maximum(frames, 0.0))
            frames += sigma * self.rng.standard_normal(frames.shape, dtype=np.float32)
        out = np.clip(np.rint(frames), 0, 255).astype(np.uint8)
        self.queue.append(out)
        while len(self.queue) > m.latency_periods + 1:
            self.queue.popleft()
        late = self.queue[0]  # latency_periods old once the queue is full; the first frame until then
        if m.drop_rate > 0 and self.shown is not None:
            dropped = self.rng.random(self.cameras) < m.drop_rate
            if dropped.any():
                late = late.copy()
                late[dropped] = self.shown[dropped]
        self.shown = late
        return late

    def _blur(self, frame: np.ndarray, v: float, omega: float) -> np.ndarray:
        """Motion blur over the exposure: yaw sweeps the image sideways, forward motion spreads it (as a box of its
        flow at `TYPICAL_DEPTH_M`)."""
        across = abs(omega) * self.m.exposure_s * self.focal
        spread = abs(v) * self.m.exposure_s * self.focal / TYPICAL_DEPTH_M
        if max(across, spread) < 0.25:
            return frame
        kx, ky = 1.0 + across + spread, 1.0 + spread
        return cv2.blur(frame, (max(1, int(round(kx))), max(1, int(round(ky))))) if max(kx, ky) >= 1.5 else \
            _sub_pixel_blur(frame, kx - 1.0)


def _sub_pixel_blur(frame: np.ndarray, amount: float) -> np.ndarray:
    """A blur shorter than two pixels: each pixel mixed with its right neighbour by ``amount``/2 either side."""
    w = min(max(amount, 0.0), 1.0) / 2.0
    out = frame * (1 - 2 * w)
    out[:, 1:] += w * frame[:, :-1]
    out[:, 0] += w * frame[:, 0]
    out[:, :-1] += w * frame[:, 1:]
    out[:, -1] += w * frame[:, -1]
    return out


class Odometry:
    """A pose integrated from the true motion of each period, with a scale error, a heading bias per metre and a
    random walk in both. It starts at the true start pose (the robot is told where the route begins).

    Args:
        model: the odometry part of the realism spec.
        start: the true start pose.
        rng: this model's stream; the run's scale error and bias are its first two draws.
    """

    def __init__(self, model: OdometryModel, start: np.ndarray, rng: np.random.Generator):
        self.m, self.rng = model, rng
        self.scale = 1.0 + model.scale_error * float(rng.uniform(-1.0, 1.0))
        self.yaw_bias = math.radians(model.yaw_bias_deg_per_m) * float(rng.uniform(-1.0, 1.0))
        self.pose = np.asarray(start, float).copy()
        self._true = self.pose.copy()

    def update(self, true_pose: np.ndarray) -> np.ndarray:
        """The odometry pose after the robot moved to ``true_pose``."""
        d = true_pose[:2] - self._true[:2]
        ds = float(d[0] * math.cos(self._true[2]) + d[1] * math.sin(self._true[2]))  # forward, signed
        dyaw = _wrap(float(true_pose[2] - self._true[2]))
        self._true = np.asarray(true_pose, float).copy()
        if ds == 0.0 and dyaw == 0.0:
            return self.pose
        root = math.sqrt(abs(ds))
        ds_o = ds * self.scale + self.m.noise_m_per_sqrt_m * root * float(self.rng.standard_normal())
        dyaw_o = dyaw + self.yaw_bias * abs(ds) + \
            math.radians(self.m.yaw_noise_deg_per_sqrt_m) * root * float(self.rng.standard_normal())
        mid = self.pose[2] + dyaw_o / 2
        self.pose = np.array([self.pose[0] + ds_o * math.cos(mid), self.pose[1] + ds_o * math.sin(mid),
                              _wrap(self.pose[2] + dyaw_o)])
        return self.pose


class Localiser:
    """A map-based localiser's estimate: the true pose off by a slow, bounded error, now and then jumping off.

    Args:
        model: the localisation part of the realism spec.
        rng: this model's stream.
    """

    def __init__(self, model: LocalisationModel, rng: np.random.Generator):
        self.m, self.rng = model, rng
        self.err = np.zeros(3)
        self.jump = np.zeros(3)
        self.jump_left_s = 0.0

    def estimate(self, true_pose: np.ndarray) -> np.ndarray:
        m, keep = self.m, math.exp(-CONTROL_DT / LOCALISER_TAU_S)
        sigma = np.array([m.error_m, m.error_m, math.radians(m.yaw_error_deg)])
        self.err = np.clip(self.err * keep + sigma * math.sqrt(1 - keep**2) * self.rng.standard_normal(3),
                           -3 * sigma, 3 * sigma)
        if self.jump_left_s > 0:
            self.jump_left_s -= CONTROL_DT
            if self.jump_left_s <= 0:
                self.jump[:] = 0.0
        elif self.rng.random() < m.jumps_per_min / 60.0 * CONTROL_DT:
            a = float(self.rng.uniform(-math.pi, math.pi))
            self.jump = np.array([m.jump_m * math.cos(a), m.jump_m * math.sin(a), 0.0])
            self.jump_left_s = m.jump_s
        p = np.asarray(true_pose, float) + self.err + self.jump
        p[2] = _wrap(p[2])
        return p


class FlawedRobot(SimRobot):
    """A `SimRobot` that reports what a robot with ``realism``'s flaws would. Same arguments as `SimRobot`, plus:

    Args:
        realism: the flaws (`sim.realism.RealismSpec`).
    """

    def __init__(self, *args, realism: RealismSpec, **kwargs):
        super().__init__(*args, pedestrian_model=realism.pedestrians, **kwargs)
        self.realism = realism
        self.camera = CameraFlaws(realism.camera, self.rig.focal, np.random.default_rng([self.seed, 21]),
                                  self.rig.cameras)
        self.odometry = Odometry(realism.odometry, self.state.pose, np.random.default_rng([self.seed, 22]))
        self.localiser = (Localiser(realism.localisation, np.random.default_rng([self.seed, 23]))
                          if realism.localisation.enabled else None)
        act = realism.actuation
        self._dead: deque[tuple[float, float]] = deque([(0.0, 0.0)] * act.dead_periods)
        self._lag_keep = math.exp(-CONTROL_DT / act.lag_s) if act.lag_s > 0 else 0.0
        self._acting = (0.0, 0.0)  # the command the base's velocity loop tracks now

    def observe(self) -> Observation:
        obs = super().observe()
        images = self.camera(obs.images, self.state.v, self.state.omega) if self.render_enabled else obs.images
        map_pose = self.localiser.estimate(self.state.pose) if self.localiser is not None else None
        return Observation(images=images, pose=self.odometry.pose.copy(), t=obs.t, extras=obs.extras,
                           map_pose=map_pose)

    def command(self, v: float, omega: float) -> None:
        self._actuate(*self.limits.clamp(v, omega))

    def stop(self) -> None:
        """A stop goes through the base's loop as any command does (a real base brakes, it does not halt)."""
        self._actuate(0.0, 0.0)

    def _actuate(self, v: float, omega: float) -> None:
        self._dead.append((v, omega))
        target = self._dead.popleft()
        k = self._lag_keep
        self._acting = (k * self._acting[0] + (1 - k) * target[0], k * self._acting[1] + (1 - k) * target[1])
        if abs(self._acting[0]) < 1e-3 and abs(self._acting[1]) < 1e-3 and target == (0.0, 0.0):
            self._acting = (0.0, 0.0)
        if self._acting == (0.0, 0.0) and self.state.v == 0.0 and self.state.omega == 0.0:
            self._step(0.0, 0.0, hard_stop=True)  # at rest: stays at rest, exactly
        else:
            self._step(*self._acting, hard_stop=False)
        self.odometry.update(self.state.pose)


def planned_route(route: Route, knowledge: RouteKnowledge, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The route a planner on a map hands the robot: ``(N, 2)`` waypoints every ``knowledge.every_m`` from the start
    to the end, each off the true centreline by a smooth seeded offset (σ ``offset_m``, keeping its sign for about
    ``offset_span_m``), and the true route distance ``(N,)`` each stands for (the planner's own distances run shorter
    through bends); None when the knowledge is exact (the centreline itself)."""
    if knowledge.every_m <= 0 and knowledge.offset_m <= 0:
        return None
    every = knowledge.every_m if knowledge.every_m > 0 else 0.5
    s = np.append(np.arange(0.0, route.length, every), route.length)
    offset = np.zeros(len(s))
    if knowledge.offset_m > 0:  # an AR(1) walk along the route: smooth, stationary, σ offset_m
        rng = np.random.default_rng([seed, 26])
        keep = math.exp(-every / knowledge.offset_span_m)
        x = float(rng.standard_normal()) * knowledge.offset_m
        for i in range(len(s)):
            offset[i] = x
            x = x * keep + knowledge.offset_m * math.sqrt(1 - keep**2) * float(rng.standard_normal())
        offset[0] = 0.0  # the robot is told where it starts: there the route is right
    return np.array([route.pose_at(float(si), float(oi))[:2] for si, oi in zip(s, offset)]), s
