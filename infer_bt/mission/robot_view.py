"""How the mission runner sees any `Robot`: the time, odometry pose, ticks and distance driven, from what the robot
itself reports.

The simulator keeps these itself, exactly (`sim.SimRobot`). Any other robot is wrapped in an `ObservedRobot`, which
keeps them from the observations the robot returns and the control periods it is commanded, and is the robot the
runner and the tree talk to. It passes every call through unchanged, so the robot sees exactly what the tree sends.
"""

from __future__ import annotations

import numpy as np

from ..robot import CONTROL_DT, Limits, Observation, RangeScan, RangeSensor, Robot, SensorHealth


class ObservedRobot:
    """A `Robot` with the runner's view of it. ``world`` is None: no simulated world for observers to draw.

    Args:
        robot: any object with the four `Robot` methods (and optionally ``limits``).
    """

    world = None

    def __init__(self, robot: Robot):
        self.inner = robot
        self.limits = getattr(robot, "limits", None) or Limits()
        self.t = 0.0  # the end of the latest control period: the latest observation's time + one period
        self.ticks = 0
        self.distance_m = 0.0  # along the odometry poses observed
        self.pose = np.zeros(3)
        self._seen: np.ndarray | None = None
        self._observed_t = 0.0

    def observe(self) -> Observation:
        obs = self.inner.observe()
        pose = np.asarray(obs.pose, float)
        if self._seen is not None:
            self.distance_m += float(np.hypot(*(pose[:2] - self._seen[:2])))
        self._seen, self.pose, self._observed_t = pose, pose, float(obs.t)
        return obs

    def command(self, v: float, omega: float) -> None:
        self.inner.command(v, omega)
        self._period()

    def stop(self) -> None:
        self.inner.stop()
        self._period()

    def request_help(self, reason: str) -> None:
        self.inner.request_help(reason)  # the robot stops: this period's command
        self._period()

    def _period(self) -> None:
        self.ticks += 1
        self.t = round(self._observed_t + CONTROL_DT, 6)


class _SensorAges:
    def sensor_ages(self) -> dict[str, float]:
        return self.inner.sensor_ages()  # type: ignore[attr-defined]


class ObservedRangeRobot(ObservedRobot):
    """An `ObservedRobot` whose robot also measures its free space (`RangeSensor`): the guard reads it."""

    def ranges(self) -> RangeScan | None:
        return self.inner.ranges()  # type: ignore[attr-defined]


def observed(robot: Robot) -> ObservedRobot:
    """``robot`` with the runner's view of it: a range sensor stays one, and so do sensors that report their age."""
    base: type[ObservedRobot] = ObservedRangeRobot if isinstance(robot, RangeSensor) else ObservedRobot
    if isinstance(robot, SensorHealth):
        base = type(f"{base.__name__}WithAges", (_SensorAges, base), {})
    return base(robot)
