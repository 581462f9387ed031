"""The ROS 2 messages the executive speaks, as DDS types: ROS 2 Jazzy's layouts, ROS 2's DDS names.

ROS 2 maps a message ``pkg/msg/Type`` to the DDS type ``pkg::msg::dds_::Type_`` and serialises it as CDR (XCDR1,
little-endian, with the 4-byte encapsulation header). `cyclonedds.idl` gives these dataclasses that CDR, so they
interoperate with any ROS 2 node on the same DDS domain; `rosbags`' ROS 2 typestore, written independently, is
the check of every layout both ways (tests/test_ros2_messages.py). Conversions to and from what the executive holds
(RGB arrays, poses, velocities) are at the end.
"""


import math
from dataclasses import dataclass, field

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32

from ..ros_formats import image_rgb, quaternion_yaw


def _name(ros_type: str) -> str:
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename=_name("builtin_interfaces/msg/Time")):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename=_name("std_msgs/msg/Header")):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Image(IdlStruct, typename=_name("sensor_msgs/msg/Image")):
    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    encoding: str = ""
    is_bigendian: uint8 = 0
    step: uint32 = 0
    data: sequence[uint8] = b""


@dataclass
class CompressedImage(IdlStruct, typename=_name("sensor_msgs/msg/CompressedImage")):
    header: Header = field(default_factory=Header)
    format: str = ""
    data: sequence[uint8] = b""


@dataclass
class Vector3(IdlStruct, typename=_name("geometry_msgs/msg/Vector3")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Point(IdlStruct, typename=_name("geometry_msgs/msg/Point")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename=_name("geometry_msgs/msg/Quaternion")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename=_name("geometry_msgs/msg/Pose")):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename=_name("geometry_msgs/msg/PoseWithCovariance")):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist(IdlStruct, typename=_name("geometry_msgs/msg/Twist")):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename=_name("geometry_msgs/msg/TwistWithCovariance")):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename=_name("nav_msgs/msg/Odometry")):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class LaserScan(IdlStruct, typename=_name("sensor_msgs/msg/LaserScan")):
    header: Header = field(default_factory=Header)
    angle_min: float32 = 0.0
    angle_max: float32 = 0.0
    angle_increment: float32 = 0.0
    time_increment: float32 = 0.0
    scan_time: float32 = 0.0
    range_min: float32 = 0.0
    range_max: float32 = 0.0
    ranges: sequence[float32] = field(default_factory=list)
    intensities: sequence[float32] = field(default_factory=list)


@dataclass
class String(IdlStruct, typename=_name("std_msgs/msg/String")):
    data: str = ""


MESSAGES: dict[str, type] = {
    "sensor_msgs/msg/Image": Image, "sensor_msgs/msg/CompressedImage": CompressedImage,
    "nav_msgs/msg/Odometry": Odometry, "sensor_msgs/msg/LaserScan": LaserScan, "geometry_msgs/msg/Twist": Twist,
    "std_msgs/msg/String": String,
}


# --- conversions -----------------------------------------------------------------------------------------------
def stamp(t_s: float) -> Time:
    """A ROS time from seconds (rounded to the nanosecond; a carry goes into the seconds)."""
    sec, nanosec = divmod(int(round(t_s * 1e9)), 1_000_000_000)
    return Time(sec, nanosec)


def seconds(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


def image_msg(rgb: np.ndarray, t_s: float, frame_id: str) -> Image:
    """An ``rgb8`` image message from ``uint8 [H, W, 3]``."""
    h, w = rgb.shape[:2]
    return Image(Header(stamp(t_s), frame_id), h, w, "rgb8", 0, 3 * w, np.ascontiguousarray(rgb, np.uint8).tobytes())


def image_array(msg: Image) -> np.ndarray:
    """``uint8 [H, W, 3]`` RGB from an image message (`ros_formats.image_rgb`: rgb8, bgr8, rgba8, bgra8, mono8).

    Raises:
        ValueError: another encoding, or a size that does not match the data.
    """
    return image_rgb(msg)


def odometry_msg(pose: np.ndarray, v: float, omega: float, t_s: float, frame_id: str = "odom",
                 child_frame_id: str = "base_link") -> Odometry:
    """An odometry message from ``(x, y, yaw)`` and the body velocities."""
    x, y, yaw = (float(a) for a in pose)
    q = Quaternion(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return Odometry(Header(stamp(t_s), frame_id), child_frame_id, PoseWithCovariance(Pose(Point(x, y, 0.0), q)),
                    TwistWithCovariance(Twist(Vector3(v, 0.0, 0.0), Vector3(0.0, 0.0, omega))))


def odometry_pose(msg: Odometry) -> np.ndarray:
    """``(x, y, yaw)`` from an odometry message (the yaw of its orientation quaternion)."""
    p = msg.pose.pose.position
    return np.array([p.x, p.y, quaternion_yaw(msg.pose.pose.orientation)])


def twist_msg(v: float, omega: float) -> Twist:
    return Twist(Vector3(float(v), 0.0, 0.0), Vector3(0.0, 0.0, float(omega)))
