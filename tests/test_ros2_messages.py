"""Every ROS 2 message the executive speaks round-trips against rosbags' ROS 2 (Jazzy) typestore, an implementation
written independently of this one: serialised here and read there, and the reverse."""

import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
typesys = pytest.importorskip("rosbags.typesys")

from infer_bt.ros2 import messages as m  # noqa: E402

STORE = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)


def as_plain(x):
    """A message (ours or rosbags') as nested Python values, for comparing the two."""
    if isinstance(x, (bytes, bytearray, memoryview)):
        return list(bytes(x))
    if isinstance(x, np.ndarray):
        return [as_plain(v) for v in x.tolist()]
    if isinstance(x, (list, tuple)):
        return [as_plain(v) for v in x]
    if hasattr(x, "__dataclass_fields__"):
        return {k: as_plain(getattr(x, k)) for k in x.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(x, float):
        return round(x, 5)
    return x


SAMPLES = {
    "sensor_msgs/msg/Image": m.image_msg(np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3), 12.25, "cam_left"),
    "sensor_msgs/msg/CompressedImage": m.CompressedImage(m.Header(m.stamp(3.5), "cam"), "jpeg", bytes([255, 216, 1, 2])),
    "nav_msgs/msg/Odometry": m.odometry_msg(np.array([1.5, -2.0, 0.7]), 0.4, -0.3, 7.1),
    "sensor_msgs/msg/LaserScan": m.LaserScan(m.Header(m.stamp(1.0), "laser"), -1.5, 1.5, 0.5, 0.0, 0.1, 0.05, 20.0,
                                             [1.0, 2.5, float("inf"), 0.3, 4.0, 5.0, 6.0], []),
    "geometry_msgs/msg/Twist": m.twist_msg(0.8, -1.2),
    "std_msgs/msg/String": m.String("OOD persists after 3 recovery attempts"),
}


@pytest.mark.parametrize("ros_type", sorted(m.MESSAGES))
def test_ours_are_read_by_rosbags_and_theirs_by_ours(ros_type):
    ours = SAMPLES[ros_type]
    theirs = STORE.deserialize_cdr(ours.serialize(), ros_type)
    assert as_plain(theirs) == as_plain(ours)
    back = m.MESSAGES[ros_type].deserialize(bytes(STORE.serialize_cdr(theirs, ros_type)))
    assert as_plain(back) == as_plain(ours) and back.serialize() == ours.serialize()


def test_the_dds_type_names_follow_ros2():
    assert m.Image.__idl_typename__ == "sensor_msgs::msg::dds_::Image_"
    assert m.Twist.__idl_typename__ == "geometry_msgs::msg::dds_::Twist_"


def test_images_poses_and_times_convert():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    assert (m.image_array(m.image_msg(rgb, 0.0, "c")) == rgb).all()
    bgr = m.Image(m.Header(), 4, 5, "bgr8", 0, 15, rgb[..., ::-1].tobytes())
    assert (m.image_array(bgr) == rgb).all()
    grey = m.image_array(m.Image(m.Header(), 4, 5, "mono8", 0, 5, rgb[..., 1].tobytes()))
    assert (grey == rgb[..., 1:2]).all() and grey.shape == (4, 5, 3)
    rgba = m.Image(m.Header(), 4, 5, "bgra8", 0, 20, np.dstack([rgb[..., ::-1], rgb[..., :1]]).tobytes())
    assert (m.image_array(rgba) == rgb).all()
    with pytest.raises(ValueError, match="encoding"):
        m.image_array(m.Image(m.Header(), 4, 5, "yuv422", 0, 10, bytes(40)))
    with pytest.raises(ValueError, match="does not fit"):
        m.image_array(m.Image(m.Header(), 4, 5, "rgb8", 0, 15, bytes(20)))
    pose = m.odometry_pose(m.odometry_msg(np.array([1.0, 2.0, -2.5]), 0.0, 0.0, 0.0))
    assert pose == pytest.approx([1.0, 2.0, -2.5])
    assert m.seconds(m.stamp(12.345678901)) == pytest.approx(12.345678901, abs=1e-9) and math.isclose(
        m.seconds(m.stamp(0.999999999999)), 1.0, abs_tol=1e-9)
