"""The seam between the executive and a robot: `Robot`, `Observation`, `Command`.

Everything downstream of this module (perception, the behaviour tree, the mission runner) talks to a `Robot`
and never to the simulator directly, so a real platform plugs in by implementing four methods.

Timing contract: one call to `command()` or `stop()` is one control period (0.1 s at 10 Hz). The simulator
advances its physics by exactly one period per call, so missions run as fast as the machine allows and are
deterministic. A real driver instead *blocks* in `command()`/`stop()` until the next control period starts
(a rate limiter), so the same runner loop runs in real time.

A ROS 2 driver, for example, would:

* subscribe to the three camera topics (``sensor_msgs/Image``) and odometry (``nav_msgs/Odometry``), keeping the
  latest message of each; ``observe()`` returns them as an `Observation` (images resized to the policy's input
  size, pose as ``(x, y, yaw)`` in the odometry frame, ``t`` from the message stamps);
* publish ``geometry_msgs/Twist`` in ``command(v, omega)`` after clamping to the platform's limits, then sleep on
  a ``rclpy`` rate until the next period;
* publish a zero twist (or call the base's e-stop service) in ``stop()``;
* publish the reason on a ``/help_request`` topic (or raise an operator alert) in ``request_help(reason)``,
  after stopping;
* optionally, implement `RangeSensor` (``ranges()`` from a ``sensor_msgs/LaserScan``, a depth image, or the
  bumpers), which the tree's guard then reads instead of estimating free space from the cameras.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

CONTROL_HZ = 10.0
CONTROL_DT = 1.0 / CONTROL_HZ
ROBOT_RADIUS_M = 0.22  # the default robot's body (a disc, the simulator's); another platform passes its own


@dataclass(frozen=True)
class Observation:
    """What the robot senses at one control period.

    Attributes:
        images: ``uint8`` array ``[3, H, W, 3]``: left, middle, right forward cameras, RGB.
        pose: ``float64`` array ``(x, y, yaw)`` from odometry, metres and radians.
        t: time in seconds since the robot was started.
        extras: driver-specific extras. The simulator puts ground truth here (route progress, collisions) for
            evaluation only; the executive must not read it.
        map_pose: optional ``(x, y, yaw)`` from a map-based localiser, in the route's frame (None: the robot has no
            localiser; the executive then aligns the route to the odometry itself).
    """

    images: np.ndarray
    pose: np.ndarray
    t: float
    extras: dict[str, Any] = field(default_factory=dict)
    map_pose: np.ndarray | None = None


@dataclass(frozen=True)
class Command:
    """A velocity command for one control period (unicycle: forward speed and yaw rate)."""

    v: float
    omega: float


@dataclass(frozen=True)
class Limits:
    """Platform velocity and acceleration limits. Commands outside them are clamped, never passed through."""

    v_max: float = 1.0
    v_min: float = -0.5  # reversing (backtrack) is slower
    omega_max: float = 1.5
    accel: float = 1.5  # m/s^2
    alpha: float = 4.0  # rad/s^2

    def clamp(self, v: float, omega: float) -> tuple[float, float]:
        """Clamp a command to the velocity limits; non-finite values become 0."""
        v = float(v) if np.isfinite(v) else 0.0
        omega = float(omega) if np.isfinite(omega) else 0.0
        return float(np.clip(v, self.v_min, self.v_max)), float(np.clip(omega, -self.omega_max, self.omega_max))


@runtime_checkable
class Robot(Protocol):
    """A mobile robot with three forward cameras and a velocity interface."""

    def observe(self) -> Observation:
        """Return the latest sensor data."""
        ...

    def command(self, v: float, omega: float) -> None:
        """Drive at forward speed ``v`` (m/s) and yaw rate ``omega`` (rad/s) for one control period."""
        ...

    def stop(self) -> None:
        """Stop the robot now and hold still for one control period."""
        ...

    def request_help(self, reason: str) -> None:
        """Stop and ask an operator for assistance, saying why."""
        ...


@dataclass(frozen=True)
class RangeScan:
    """What the robot perceives of its free space: the distance to the nearest thing along each bearing.

    Attributes:
        bearings: rad relative to the heading, left positive (0 ahead, ±π behind).
        ranges: metres from the robot's centre to the nearest surface seen along each bearing (``inf``: nothing
            seen out to the sensor's reach).
        min_range: the shortest distance the sensor can report; anything nearer reads as this.
        source: who measured it (``proximity net``, ``bumper``, ``depth camera`` …), for the guard's messages.
    """

    bearings: np.ndarray
    ranges: np.ndarray
    min_range: float = 0.0
    source: str = "range sensor"


@runtime_checkable
class RangeSensor(Protocol):
    """Optional: a `Robot` that also measures its free space (a depth camera, a laser, a bumper as a very short range).

    When the robot implements it, the tree's guarded macro-actions read it; when it does not, they read the OOD-aware
    policy's estimate from the camera images (the proximity net's per-cell nearness, when the model has one). A ROS 2
    driver would fill it from a ``sensor_msgs/LaserScan`` (bearings ``angle_min + i·angle_increment``) and report a
    pressed bumper as a range of 0 at its bearing.
    """

    def ranges(self) -> RangeScan | None:
        """The latest scan, or None when there is none this period."""
        ...


@runtime_checkable
class GroundTruth(Protocol):
    """Optional, for evaluation only: what a simulator knows and a robot does not (`sim.SimRobot` has it).

    The mission runner reads it when the robot has it, to end a run at a collision and to record the injected
    failures in the summary; the executive (the tree, the policy) never does. A run on a robot without it says so
    (the summary's ``ground_truth: false``) and ends only by its legs, a help request or a time budget.
    """

    collision: Any  # None, or what was hit (``.kind``, ``.t_s``)

    def pop_failure_events(self) -> list:
        """The failure events since the last call (each with ``.type`` and ``as_dict()``)."""
        ...


@runtime_checkable
class SensorHealth(Protocol):
    """Optional: a robot whose sensors arrive as messages (a ROS 2 driver) says how old each one's latest is. The
    runner's watchdog (`mission.realtime.SensorWatchdog`) stops a run when one falls silent."""

    def sensor_ages(self) -> dict[str, float]:
        """Seconds since each sensor's latest message, by a name that says which (``camera /cam_left``)."""
        ...
