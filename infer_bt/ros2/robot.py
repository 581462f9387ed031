"""A ROS 2 robot over DDS: three cameras and odometry in, velocity commands, the help request and the tree's status
out, as the four-method `Robot` the runner drives.

Topics follow ROS 2 (`Ros2Topics`; the DDS names and QoS are `ros2.dds`'s). `observe` returns, for every camera
and the odometry, its first message stamped after the one the previous observation used: a fresh set each control
period, which also keeps a simulator served one period per command (`infer-bt sim-serve --lockstep`) in step. It
waits up to ``first_wait_s`` for the first set (discovery takes a moment), then up to ``fresh_wait_s`` for each next
one, and returns the latest it has if none came: a topic that falls silent is not hidden, `sensor_ages` reports how
long ago each last arrived, and the runner's watchdog stops the run when one is older than its ``stale_s``. A
``scan`` topic, when given, makes the robot a `RangeSensor` for the tree's guard.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..robot import Limits, Observation, RangeScan
from ..ros_formats import image_rgb
from .dds import Node
from .messages import (
    CompressedImage,
    Image,
    LaserScan,
    Odometry,
    String,
    Twist,
    odometry_pose,
    seconds,
    twist_msg,
)


@dataclass(frozen=True)
class Ros2Topics:
    """The robot's topics (ROS 2 names; DDS adds ``rt/``).

    Attributes:
        cameras: left, middle and right ``sensor_msgs/msg/Image`` (`ros_formats.image_rgb`'s encodings), or one.
        odom: ``nav_msgs/msg/Odometry``: the pose the executive reads, and the observation's time.
        scan: an optional ``sensor_msgs/msg/LaserScan`` for the guard.
        cmd_vel: ``geometry_msgs/msg/Twist`` out. help, status: ``std_msgs/msg/String`` out.
        compressed: the cameras publish ``sensor_msgs/msg/CompressedImage`` (JPEG or PNG) instead.
    """

    cameras: tuple[str, ...] = ("/camera/left/image_raw", "/camera/middle/image_raw", "/camera/right/image_raw")
    odom: str = "/odom"
    scan: str | None = None
    cmd_vel: str = "/cmd_vel"
    help: str = "/infer/help"
    status: str = "/infer/status"
    compressed: bool = False

    @classmethod
    def of(cls, spec) -> "Ros2Topics":
        """From a mission's ``ros2:`` section (`mission.schema.Ros2Spec`)."""
        return cls(tuple(spec.cameras), spec.odom, spec.scan, spec.cmd_vel, spec.help, spec.status, spec.compressed)


class Ros2Robot:
    """The executive's robot on a ROS 2 graph.

    Args:
        topics: what to subscribe to and publish on.
        image_size: ``(H, W)`` each camera image is resized to (None: as it arrives; the policy's size is expected).
        first_wait_s: how long the first `observe` waits for every topic (then it raises `TimeoutError`).
        fresh_wait_s: how long a later `observe` waits for a newer message of every topic.
        node: the DDS node (default: a new one, on the loopback configuration unless ``CYCLONEDDS_URI`` says else).
        limits: the platform's limits (the guard clamps every command to them).
        clock: the wall clock (replaced in tests).
    """

    def __init__(self, topics: Ros2Topics | None = None, image_size: tuple[int, int] | None = None,
                 first_wait_s: float = 10.0, fresh_wait_s: float = 0.1, node: Node | None = None,
                 limits: Limits | None = None, clock: Callable[[], float] = time.monotonic):
        self.topics = topics or Ros2Topics()
        self.image_size, self.clock = image_size, clock
        self.first_wait_s, self.fresh_wait_s = first_wait_s, fresh_wait_s
        self.limits = limits or Limits()
        self.node = node or Node()
        camera_type = CompressedImage if self.topics.compressed else Image
        self._readers = {name: self.node.subscription(name, camera_type) for name in self.topics.cameras}
        self._readers[self.topics.odom] = self.node.subscription(self.topics.odom, Odometry)
        if self.topics.scan:
            self._readers[self.topics.scan] = self.node.subscription(self.topics.scan, LaserScan)
        self._cmd = self.node.publisher(self.topics.cmd_vel, Twist)
        self._help = self.node.publisher(self.topics.help, String)
        self._status = self.node.publisher(self.topics.status, String)
        self._latest: dict[str, tuple[object, float]] = {}  # topic -> (message, when it arrived)
        self._started = clock()
        self._used: dict[str, float] | None = None  # topic -> the stamp the previous observation used

    # --- the Robot interface --------------------------------------------------------------------------------
    def observe(self) -> Observation:
        needed = (*self.topics.cameras, self.topics.odom)
        first = self._used is None
        deadline = self.clock() + (self.first_wait_s if first else self.fresh_wait_s)
        while True:
            self._poll()
            if all(t in self._latest for t in needed) and (first or all(
                    self._stamp(t) > self._used[t] for t in needed)):  # type: ignore[index]
                break
            if self.clock() > deadline:
                missing = [t for t in needed if t not in self._latest]
                if missing:
                    raise TimeoutError(f"no message on {', '.join(missing)} within {self.first_wait_s:g} s")
                break  # nothing newer: the latest, stale (the watchdog reads the ages)
            time.sleep(0.0005)
        if first:  # a command written before the robot's /cmd_vel reader is discovered would be lost
            while not self._cmd.get_matched_subscriptions():
                if self.clock() > deadline:
                    raise TimeoutError(f"nothing subscribes to {self.topics.cmd_vel} within {self.first_wait_s:g} s")
                time.sleep(0.001)
        self._used = {t: self._stamp(t) for t in needed}
        images = np.stack([self._image(self._latest[t][0]) for t in self.topics.cameras])  # type: ignore[arg-type]
        odom: Odometry = self._latest[self.topics.odom][0]  # type: ignore[assignment]
        return Observation(images=images, pose=odometry_pose(odom), t=seconds(odom.header.stamp))

    def command(self, v: float, omega: float) -> None:
        self._cmd.write(twist_msg(v, omega))

    def stop(self) -> None:
        self._cmd.write(twist_msg(0.0, 0.0))

    def request_help(self, reason: str) -> None:
        self.stop()
        self._help.write(String(reason))

    # --- what else a ROS 2 robot offers ---------------------------------------------------------------------
    def publish_status(self, text: str) -> None:
        """The tree's status this tick (active node, statuses, score against bound, bins), for any ROS 2 tool."""
        self._status.write(String(text))

    def sensor_ages(self) -> dict[str, float]:
        """Seconds since each camera's and the odometry's latest message arrived (since the start, for one that
        never did)."""
        self._poll()
        now = self.clock()
        names = [(f"camera {t}", t) for t in self.topics.cameras] + [(f"odometry {self.topics.odom}", self.topics.odom)]
        return {name: now - self._latest.get(t, (None, self._started))[1] for name, t in names}

    def close(self) -> None:
        self.stop()

    # --- internals ------------------------------------------------------------------------------------------
    def _poll(self) -> None:
        for topic, reader in self._readers.items():
            msgs = reader.take(N=16)
            if msgs:
                self._latest[topic] = (msgs[-1], self.clock())

    def _stamp(self, topic: str) -> float:
        return seconds(self._latest[topic][0].header.stamp)  # type: ignore[attr-defined]

    def _image(self, msg: Image | CompressedImage) -> np.ndarray:
        import cv2

        img = image_rgb(msg)  # an Image or a CompressedImage
        if self.image_size is not None and img.shape[:2] != tuple(self.image_size):
            img = cv2.resize(img, (self.image_size[1], self.image_size[0]), interpolation=cv2.INTER_AREA)
        return img


class Ros2RangeRobot(Ros2Robot):
    """A `Ros2Robot` with a ``scan`` topic: a `RangeSensor` for the guard."""

    def ranges(self) -> RangeScan | None:
        self._poll()
        got = self._latest.get(self.topics.scan or "")
        if got is None:
            return None
        scan: LaserScan = got[0]  # type: ignore[assignment]
        r = np.asarray(scan.ranges, float)
        bearings = scan.angle_min + scan.angle_increment * np.arange(len(r))
        r = np.where(np.isfinite(r) & (r <= scan.range_max), np.maximum(r, scan.range_min), np.inf)
        return RangeScan(bearings, r, float(scan.range_min), f"laser {self.topics.scan}")


def ros2_robot(topics: Ros2Topics | None = None, **kwargs) -> Ros2Robot:
    """The ROS 2 robot for ``topics``: a `RangeSensor` when it names a scan topic."""
    topics = topics or Ros2Topics()
    return (Ros2RangeRobot if topics.scan else Ros2Robot)(topics, **kwargs)
