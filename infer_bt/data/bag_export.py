"""Writing episodes as a robot's recording: a ROS 1 bag, or a ROS 2 bag in sqlite3 or MCAP, with `rosbags`.

Per frame: each camera's ``sensor_msgs/Image`` (rgb8), the odometry (``nav_msgs/Odometry``: the pose, and the
executed action as its twist), the executed action on the command topic (``geometry_msgs/Twist``), and the depth
labels' cells as a ``32FC1`` image per camera when the episode has them (one pixel per cell, in metres). Stamps are
the frames' times (``Episode.times``), each episode after the one before with a second between. What a simulated
drive looks like to a bag tool (Foxglove, ``ros2 bag info``), and what `data.bag_import` is tested against.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable

import numpy as np

from .bag_import import BagTopics
from .episodes import Episode

FORMATS = ("ros1", "sqlite3", "mcap")
DEFAULT_CAMERAS = ("/camera/left/image_raw", "/camera/middle/image_raw", "/camera/right/image_raw")
DEFAULT_CAMERA = ("/camera/image_raw",)


def default_topics(cameras: int, depth: bool = False) -> BagTopics:
    """The topics `write_bag` uses for a rig of ``cameras`` (and `infer-bt import-bag`'s defaults)."""
    cams = DEFAULT_CAMERAS if cameras == 3 else DEFAULT_CAMERA
    return BagTopics(cams, "/odom", "/cmd_vel", tuple(c.replace("image_raw", "depth") for c in cams) if depth else ())


def write_bag(episodes: Iterable[Episode], path: str | Path, fmt: str = "mcap", topics: BagTopics | None = None,
              t0_s: float = 100.0) -> BagTopics:
    """Write ``episodes`` into a new bag at ``path`` (a ``.bag`` file for ``ros1``, else a bag folder); returns the
    topics written."""
    from rosbags.typesys import Stores, get_typestore

    if fmt not in FORMATS:
        raise ValueError(f"bag format {fmt!r}: one of {', '.join(FORMATS)}")
    episodes = list(episodes)
    if not episodes:
        raise ValueError("no episodes to write")
    cams = episodes[0].images.shape[1]
    depth = all(e.inv_depth is not None for e in episodes)
    topics = topics or default_topics(cams, depth)
    ros1 = fmt == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY)
    T = store.types
    writer = _writer(Path(path), fmt)
    writer.open()
    try:
        conn = {t: writer.add_connection(t, "sensor_msgs/msg/Image", typestore=store) for t in topics.cameras}
        conn.update({t: writer.add_connection(t, "sensor_msgs/msg/Image", typestore=store) for t in topics.depth})
        conn[topics.odom] = writer.add_connection(topics.odom, "nav_msgs/msg/Odometry", typestore=store)
        if topics.cmd:
            conn[topics.cmd] = writer.add_connection(topics.cmd, "geometry_msgs/msg/Twist", typestore=store)

        def put(topic: str, t: float, msg, kind: str) -> None:
            data = store.serialize_ros1(msg, kind) if ros1 else store.serialize_cdr(msg, kind)
            writer.write(conn[topic], int(round(t * 1e9)), data)

        def header(t: float, frame: str):
            sec, ns = divmod(int(round(t * 1e9)), 1_000_000_000)
            extra = {"seq": 0} if ros1 else {}
            return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns),
                                            frame_id=frame, **extra)

        def vec(x=0.0, y=0.0, z=0.0):
            return T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

        start = t0_s
        for ep in episodes:
            times = start + ep.times() - ep.times()[0]
            for k, t in enumerate(times):
                for c, topic in enumerate(topics.cameras):
                    img = np.ascontiguousarray(ep.images[k, c, ..., :3])
                    put(topic, t, T["sensor_msgs/msg/Image"](header=header(t, topic.strip("/")), height=img.shape[0],
                        width=img.shape[1], encoding="rgb8", is_bigendian=0, step=3 * img.shape[1],
                        data=img.reshape(-1)), "sensor_msgs/msg/Image")
                for c, topic in enumerate(topics.depth if ep.inv_depth is not None else ()):
                    d = (1.0 / np.maximum(ep.inv_depth[k, c].astype(np.float32), 1e-3)).astype("<f4")
                    put(topic, t, T["sensor_msgs/msg/Image"](header=header(t, topic.strip("/")), height=d.shape[0],
                        width=d.shape[1], encoding="32FC1", is_bigendian=0, step=4 * d.shape[1],
                        data=np.frombuffer(d.tobytes(), np.uint8)), "sensor_msgs/msg/Image")
                x, y, yaw = (float(a) for a in ep.pose[k])
                v, w = (float(a) for a in ep.executed[k])
                q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
                pose = T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                                     orientation=q), covariance=np.zeros(36))
                twist = T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=vec(v), angular=vec(z=w)), covariance=np.zeros(36))
                put(topics.odom, t, T["nav_msgs/msg/Odometry"](header=header(t, "odom"), child_frame_id="base_link",
                                                                pose=pose, twist=twist), "nav_msgs/msg/Odometry")
                if topics.cmd:
                    put(topics.cmd, t, T["geometry_msgs/msg/Twist"](linear=vec(v), angular=vec(z=w)),
                        "geometry_msgs/msg/Twist")
            start = float(times[-1]) + 1.0
    finally:
        writer.close()
    return topics


def _writer(path: Path, fmt: str):
    if path.exists():
        raise ValueError(f"{path}: exists already; choose another path")
    if fmt == "ros1":
        from rosbags.rosbag1 import Writer as Ros1Writer

        return Ros1Writer(path)
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=9, storage_plugin=plugin)
