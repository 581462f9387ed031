"""What ROS messages hold, as the executive holds it: images as RGB arrays, depth in metres, a yaw, a stamp.

Duck-typed on the messages' fields, so the same conversions serve the DDS dataclasses of a live robot
(`ros2.messages`) and the messages `rosbags` reads from a bag (ROS 1 or ROS 2). No ROS install and no DDS here.
"""

from __future__ import annotations

import math

import numpy as np

COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("32FC1", "16UC1")  # metres, millimetres (REP 118)


def image_rgb(msg) -> np.ndarray:
    """``uint8 [H, W, 3]`` RGB from a ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8 or mono8) or a
    ``CompressedImage`` (anything OpenCV decodes: JPEG, PNG).

    Raises:
        ValueError: another encoding, a size that does not match the data, or bytes that do not decode.
    """
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):  # CompressedImage
        import cv2

        bgr = cv2.imdecode(np.frombuffer(bytes(msg.data), np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"a compressed image ({msg.format!r}) that does not decode")
        return bgr[..., ::-1].copy()
    if msg.encoding not in COLOUR_ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r}: one of {', '.join(COLOUR_ENCODINGS)} expected")
    channels = {"mono8": 1, "rgba8": 4, "bgra8": 4}.get(msg.encoding, 3)
    px = _pixels(msg, channels, np.uint8)
    if channels == 1:
        return np.repeat(px, 3, axis=2)
    rgb = px[..., :3]
    return rgb[..., ::-1].copy() if msg.encoding.startswith("bgr") else rgb.copy()


def depth_m(msg) -> np.ndarray:
    """``float32 [H, W]`` depth in metres from a ``32FC1`` (m) or ``16UC1`` (mm) image; no reading (0, NaN) is inf.

    Raises:
        ValueError: another encoding, or a size that does not match the data.
    """
    if msg.encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth encoding {msg.encoding!r}: one of {', '.join(DEPTH_ENCODINGS)} expected")
    big = bool(getattr(msg, "is_bigendian", 0))
    if msg.encoding == "32FC1":
        d = _pixels(msg, 1, np.dtype(">f4" if big else "<f4"))[..., 0].astype(np.float32)
    else:
        d = _pixels(msg, 1, np.dtype(">u2" if big else "<u2"))[..., 0].astype(np.float32) / 1000.0
    return np.where(np.isfinite(d) & (d > 0), d, np.inf).astype(np.float32)


def _pixels(msg, channels: int, dtype) -> np.ndarray:
    """The image's rows (``step`` bytes each) as ``[H, W, channels]`` of ``dtype``."""
    dtype = np.dtype(dtype)
    data = np.frombuffer(bytes(msg.data), np.uint8)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * dtype.itemsize
    if h <= 0 or w <= 0 or step < row or len(data) < step * h:
        raise ValueError(f"image {w}x{h} does not fit its {len(data)} bytes (step {step})")
    rows = data[: step * h].reshape(h, step)[:, :row]
    return np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels)


def quaternion_yaw(q) -> float:
    """The yaw (rad) of an orientation quaternion with fields x, y, z, w."""
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def stamp_s(t) -> float:
    """Seconds from a ROS time (``sec`` and ``nanosec``, as both ROS 1 and ROS 2 messages read through rosbags and
    DDS have them)."""
    return int(t.sec) + int(t.nanosec) * 1e-9
