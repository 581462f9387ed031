"""Recording a run as a ROS 2 bag (rosbags' writer, MCAP storage): what the robot saw and what the executive sent.

Per tick: the three camera images, the odometry, the command, and the tree's status; the help request when one is
made. Messages are the same CDR the robot's topics carry (`ros2.messages`), stamped with the observation's time, so
`ros2 bag`, Foxglove and rosbags read the bag as a recording of the robot. The bag is written into a temporary
folder beside its path and moved there when the run ends (a bag is a folder: never left half-written under its
name).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .messages import String, image_msg, odometry_msg, twist_msg
from .robot import Ros2Topics


class BagRecorder:
    """An observer of the mission runner that writes a ROS 2 bag.

    Args:
        path: the bag folder to create (it must not exist).
        topics: the topic names to record under (a robot's own, for a ROS 2 run).
    """

    def __init__(self, path: str | Path, topics: Ros2Topics | None = None):
        self.path = Path(path)
        self.topics = topics or Ros2Topics()
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.partial")  # holds the bag until the end
        self.error: str | None = None
        self.counts: dict[str, int] = {}
        self._writer: Writer | None = None

    def on_start(self, runner) -> None:
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        store = get_typestore(Stores.ROS2_JAZZY)
        self.tmp.mkdir()
        self._writer = Writer(self.tmp / self.path.name, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        add = self._writer.add_connection
        self._conn = {t: add(t, "sensor_msgs/msg/Image", typestore=store) for t in self.topics.cameras}
        self._conn[self.topics.odom] = add(self.topics.odom, "nav_msgs/msg/Odometry", typestore=store)
        self._conn[self.topics.cmd_vel] = add(self.topics.cmd_vel, "geometry_msgs/msg/Twist", typestore=store)
        self._conn[self.topics.status] = add(self.topics.status, "std_msgs/msg/String", typestore=store)
        self._conn[self.topics.help] = add(self.topics.help, "std_msgs/msg/String", typestore=store)

    def _write(self, topic: str, t_s: float, msg) -> None:
        assert self._writer is not None
        self._writer.write(self._conn[topic], int(round(t_s * 1e9)), msg.serialize())
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def on_tick(self, runner) -> None:
        obs = runner.services.observation
        if obs is None or self._writer is None:
            return
        for topic, img in zip(self.topics.cameras, obs.images):
            self._write(topic, obs.t, image_msg(img, obs.t, topic.strip("/").replace("/", "_")))
        v, w = runner.guard.last_command
        self._write(self.topics.odom, obs.t, odometry_msg(obs.pose, v, w, obs.t))
        self._write(self.topics.cmd_vel, obs.t, twist_msg(v, w))
        p = runner.perception()
        self._write(self.topics.status, obs.t, String(json.dumps({
            "active": runner.active(), "score": None if p is None else round(float(p.score), 4),
            "bound": None if p is None else round(float(p.bound), 4),
            "ood_bins": None if p is None else [bool(b) for b in p.bin_ood]})))

    def on_event(self, event) -> None:
        if event.kind == "get_help" and self._writer is not None:
            self._write(self.topics.help, event.t_s, String(event.detail or ""))

    def on_end(self, runner) -> None:
        if self._writer is None:
            return
        try:
            self._writer.close()
            os.replace(self.tmp / self.path.name, self.path)
            self.tmp.rmdir()
        except OSError as e:
            self.error = f"cannot write: {e.strerror or e}"
            shutil.rmtree(self.tmp, ignore_errors=True)
