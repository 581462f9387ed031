"""Importing a robot's recording (a ROS 1 bag, a ROS 2 bag in sqlite3 or MCAP) into episodes, with `rosbags`.

The recording is resampled onto the control period's grid (10 Hz): at each tick every topic's message nearest in
time is taken when it lies within ``tolerance_s`` (default 0.05 s, half a period), and no message serves two ticks.
A tick where a topic has no such message is a **gap**: the episode ends before it and a new one starts after it, and
the gap is reported (its times and the topics missing). Nothing is interpolated or repeated. A camera whose stamps
jump by more than 1.5 of its median period has **dropped frames**, reported with their times, whether or not a tick
lost its frame.

- Images: every camera topic (``sensor_msgs/Image`` rgb8, bgr8, rgba8, bgra8 or mono8, or ``CompressedImage``),
  resized to the rig (OpenCV's area filter).
- Poses: the odometry (``nav_msgs/Odometry``): x, y and the yaw of its quaternion, in float64.
- Actions: the recorded command (``geometry_msgs/Twist`` or ``TwistStamped``), or else the motion between two ticks'
  odometry, inverted exactly for a unicycle at constant (v, ω) over the interval; then each run's last tick has no
  action and is left out.
- Depth (optional): a depth image per camera (``32FC1`` m or ``16UC1`` mm) → the ``inv_depth`` label.

Stamps are the messages' header stamps (``stamp: bag`` for the recorder's receive times; a ``Twist`` has no header,
and a driver may leave its stamp at zero: then the receive time). The import is resumable: episodes are written as
they are finished, each listed in the manifest at once, and a rerun with the same bag and options writes only what
is missing.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..ros_formats import depth_m, image_rgb, quaternion_yaw, stamp_s
from ..sim.render import CameraRig
from ..sim.robot import pooled_inverse_depth
from .episodes import FORMAT_VERSION, Episode, read_manifest, save_episode, write_manifest

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
ODOM_TYPES = ("nav_msgs/msg/Odometry",)
CMD_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
DEPTH_TYPES = ("sensor_msgs/msg/Image",)
TOLERANCE_S = 0.05
HZ = 10.0
MIN_FRAMES = 10
MAX_FRAMES = 3000  # a longer run is cut into episodes of this many frames (5 min at 10 Hz): not a gap
DROP_FACTOR = 1.5  # a camera stamp interval over this many median periods is dropped frames


@dataclass(frozen=True)
class BagTopics:
    """The topics an import reads.

    Attributes:
        cameras: the camera topics, left to right (three, or one).
        odom: the odometry topic.
        cmd: the command topic (None: actions from the odometry).
        depth: one depth topic per camera, in the cameras' order (empty: no depth labels).
    """

    cameras: tuple[str, ...]
    odom: str = "/odom"
    cmd: str | None = None
    depth: tuple[str, ...] = ()


@dataclass
class ImportReport:
    """What an import found: episodes written, gaps, dropped frames and runs too short to keep."""

    episodes: int = 0
    frames: int = 0
    written: int = 0  # episodes this call wrote (a resumed import wrote the rest before)
    start_s: float = 0.0  # the first tick's time
    gaps: list[dict] = field(default_factory=list)  # {start_s, end_s, ticks, topics}
    dropped: dict[str, list[float]] = field(default_factory=dict)  # camera topic -> times of its stamp jumps
    short: list[dict] = field(default_factory=list)  # {start_s, frames}: runs under min_frames, not kept

    def lines(self) -> list[str]:
        """The report as lines for a terminal (times from the first tick)."""
        out = [f"gap {g['start_s'] - self.start_s:.2f}–{g['end_s'] - self.start_s:.2f} s ({g['ticks']} ticks): no "
               f"message within tolerance on {', '.join(g['topics'])}" for g in self.gaps]
        out += [f"dropped frames on {t}: {len(v)} stamp jumps (first at {v[0] - self.start_s:.2f} s)"
                for t, v in self.dropped.items() if v]
        out += [f"run at {s['start_s'] - self.start_s:.2f} s: {s['frames']} frames, under the minimum; not kept"
                for s in self.short]
        return out


def import_bag(bag: str | Path, out: str | Path, topics: BagTopics, rig: CameraRig, *, split: str = "train",
               tolerance_s: float = TOLERANCE_S, hz: float = HZ, stamp: str = "header", min_frames: int = MIN_FRAMES,
               max_frames: int = MAX_FRAMES,
               on_progress: Callable[[str, int, int], None] | None = None) -> ImportReport:
    """Import ``bag`` into the dataset folder ``out`` (created; an interrupted import is resumed).

    Raises:
        ValueError: a bag that cannot be read, a topic it lacks or of the wrong type, a rig that does not match the
            cameras, or an ``out`` that holds another import. Each names the bag or the folder.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    bag, out = Path(bag), Path(out)
    if len(topics.cameras) != rig.cameras:
        raise ValueError(f"--cameras: {len(topics.cameras)} topics for a rig of {rig.cameras} cameras")
    if topics.depth and len(topics.depth) != len(topics.cameras):
        raise ValueError(f"--depth: {len(topics.depth)} topics for {len(topics.cameras)} cameras (one per camera)")
    if stamp not in ("header", "bag"):
        raise ValueError(f"stamp: {stamp!r} is not header or bag")
    progress = on_progress or (lambda *a: None)
    source = {"bag": bag.name, "bytes": _size(bag), "topics": asdict(topics), "tolerance_s": tolerance_s, "hz": hz,
              "stamp": stamp, "min_frames": min_frames, "max_frames": max_frames}
    config = {"rig": rig.to_dict(), "source": source}
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY))
        reader.open()
    except (AnyReaderError, OSError, ValueError, KeyError) as e:
        raise ValueError(f"{bag}: not a readable ROS 1 or ROS 2 bag ({type(e).__name__}: {e})") from None
    try:
        conns = _connections(reader, bag, topics)
        manifest = _open_manifest(out, split, config)  # only once the bag has what the import reads
        total = sum(c.msgcount for cs in conns.values() for c in cs)
        index = _index(reader, conns, topics, stamp, lambda k: progress("index", k, total))
        plan = _plan(index, topics, tolerance_s, hz, min_frames, max_frames)
        report = plan.report
        report.dropped = {t: _drops(index.stamps[t]) for t in topics.cameras}
        done = {e["index"] for e in manifest["episodes"]}
        todo = [k for k in range(len(plan.runs)) if k not in done]
        if todo:
            report.written = _write(reader, conns, index, plan, todo, topics, rig, out, manifest, bag,
                                    lambda k: progress("images", k, total))
    finally:
        reader.close()
    manifest["import"] = {"complete": True, "gaps": report.gaps, "dropped": report.dropped, "short": report.short}
    write_manifest(out, manifest)
    report.episodes, report.frames = manifest["counts"]["episodes"], manifest["counts"]["frames"]
    return report


def _size(bag: Path) -> int:
    return sum(p.stat().st_size for p in bag.rglob("*") if p.is_file()) if bag.is_dir() else bag.stat().st_size


def _open_manifest(out: Path, split: str, config: dict) -> dict:
    import json

    if (out / "manifest.json").exists():
        manifest = read_manifest(out)
        if (manifest.get("split"), manifest["config"]) != (split, json.loads(json.dumps(config))):
            raise ValueError(f"{out} holds a different dataset (another bag, rig or options); choose another --out")
        return manifest
    manifest = {"format_version": FORMAT_VERSION, "seed": None, "split": split, "style": None, "config": config,
                "episodes": [], "import": {"complete": False}}
    write_manifest(out, manifest)
    return manifest


def _connections(reader, bag: Path, topics: BagTopics) -> dict[str, list]:
    """Each topic's connections, checked for type; ValueError naming the bag, the topic and what it has."""
    wanted = [(t, IMAGE_TYPES, "--cameras") for t in topics.cameras] + [(topics.odom, ODOM_TYPES, "--odom")]
    if topics.cmd:
        wanted.append((topics.cmd, CMD_TYPES, "--cmd"))
    wanted += [(t, DEPTH_TYPES, "--depth") for t in topics.depth]
    have = {}
    for c in reader.connections:
        have.setdefault(c.topic, []).append(c)
    conns = {}
    for topic, types, option in wanted:
        found = have.get(topic)
        if not found:
            listed = ", ".join(f"{t} ({cs[0].msgtype})" for t, cs in sorted(have.items())) or "none"
            raise ValueError(f"{bag}: {option}: no topic {topic!r} in the bag (it has: {listed})")
        if found[0].msgtype not in types:
            raise ValueError(f"{bag}: {option}: {topic} is {found[0].msgtype}, not {' or '.join(types)}")
        conns[topic] = found
    return conns


@dataclass
class _Index:
    stamps: dict[str, np.ndarray]  # per topic, each message's time in reading order
    odom: np.ndarray  # [N, 3] x, y, yaw per odometry message
    cmd: np.ndarray | None  # [N, 2] v, ω per command message


def _index(reader, conns: dict, topics: BagTopics, stamp: str, tick: Callable[[int], None]) -> _Index:
    """The first pass: every message's time, and the odometry and commands themselves."""
    stamps: dict[str, list[float]] = {t: [] for t in conns}
    odom, cmd = [], []
    every = [c for cs in conns.values() for c in cs]
    for k, (conn, t_ns, raw) in enumerate(reader.messages(connections=every)):
        msg = reader.deserialize(raw, conn.msgtype)
        header = getattr(msg, "header", None)
        t = stamp_s(header.stamp) if stamp == "header" and header is not None else 0.0
        if t <= 0.0:  # no header, or a driver that leaves its stamp unset: the recorder's receive time
            t = t_ns * 1e-9
        stamps[conn.topic].append(t)
        if conn.topic == topics.odom:
            p = msg.pose.pose.position
            odom.append((p.x, p.y, quaternion_yaw(msg.pose.pose.orientation)))
        elif conn.topic == topics.cmd:
            tw = msg.twist if hasattr(msg, "twist") else msg
            cmd.append((tw.linear.x, tw.angular.z))
        if k % 200 == 0:
            tick(k)
    return _Index({t: np.array(v, float) for t, v in stamps.items()}, np.array(odom, float).reshape(-1, 3),
                  np.array(cmd, float).reshape(-1, 2) if topics.cmd else None)


@dataclass
class _Plan:
    ticks: np.ndarray  # [N] tick times
    pick: dict[str, np.ndarray]  # per topic, the message index each tick takes (-1: none)
    runs: list[tuple[int, int]]  # [start, end) tick ranges, one per episode
    report: ImportReport


def _plan(index: _Index, topics: BagTopics, tol: float, hz: float, min_frames: int, max_frames: int) -> _Plan:
    """The tick grid, each topic's message at each tick, the gaps and the episodes' tick ranges."""
    required = [*topics.cameras, topics.odom, *([topics.cmd] if topics.cmd else []), *topics.depth]
    empty = [t for t in required if len(index.stamps[t]) == 0]
    if empty:
        raise ValueError(f"no messages on {', '.join(empty)}")
    t0 = max(float(index.stamps[t].min()) for t in required)
    t1 = min(float(index.stamps[t].max()) for t in required)
    n = int(math.floor((t1 - t0) * hz + 1e-9)) + 1 if t1 >= t0 else 0
    ticks = t0 + np.arange(n) / hz
    pick, ok = {}, {}
    for t in required:
        s = index.stamps[t]
        order = np.argsort(s, kind="stable")
        sorted_s = s[order]
        j = np.clip(np.searchsorted(sorted_s, ticks), 1, max(len(s) - 1, 1))
        left = np.abs(ticks - sorted_s[j - 1])
        right = np.abs(sorted_s[np.minimum(j, len(s) - 1)] - ticks)
        best = np.where(right < left, j, j - 1) if len(s) > 1 else np.zeros(n, int)
        near = np.minimum(left, right) if len(s) > 1 else np.abs(ticks - sorted_s[0])
        msg = order[best]
        good = near <= tol + 1e-9
        good[1:] &= ~(good[:-1] & (msg[1:] == msg[:-1]))  # a message serves one tick only (the first)
        pick[t], ok[t] = np.where(good, msg, -1), good
    all_ok = np.all([ok[t] for t in required], axis=0) if n else np.zeros(0, bool)
    report = ImportReport(start_s=float(t0) if n else 0.0)
    runs: list[tuple[int, int]] = []
    k = 0
    while k < n:
        if not all_ok[k]:
            e = k
            while e < n and not all_ok[e]:
                e += 1
            missing = sorted({t for t in required if not ok[t][k:e].all()})
            report.gaps.append({"start_s": float(ticks[k]), "end_s": float(ticks[e - 1]), "ticks": e - k,
                                "topics": missing})
            k = e
            continue
        e = k
        while e < n and all_ok[e]:
            e += 1
        end = e if topics.cmd else e - 1  # from odometry: the last tick's action needs the next tick's pose
        for a in range(k, end, max_frames):
            b = min(a + max_frames, end)
            if b - a >= min_frames:
                runs.append((a, b))
            else:
                report.short.append({"start_s": float(ticks[a]), "frames": b - a})
        k = e
    return _Plan(ticks, pick, runs, report)


def _drops(stamps: np.ndarray) -> list[float]:
    """The times at which a camera's stamps jump by more than `DROP_FACTOR` median periods."""
    s = np.sort(stamps)
    if len(s) < 3:
        return []
    d = np.diff(s)
    period = float(np.median(d))
    return [float(x) for x in s[1:][d > DROP_FACTOR * period]] if period > 0 else []


def odometry_actions(poses: np.ndarray, times: np.ndarray) -> np.ndarray:
    """``[N-1, 2]`` (v, ω) that move a unicycle from each pose to the next at constant velocity over the interval
    (the exact inverse of `sim.kinematics.integrate`): ω from the turn, v from the chord (signed by the direction
    of travel)."""
    dt = np.maximum(np.diff(times), 1e-6)
    dyaw = (np.diff(poses[:, 2]) + np.pi) % (2 * np.pi) - np.pi
    omega = dyaw / dt
    d = np.diff(poses[:, :2], axis=0)
    mid = poses[:-1, 2] + dyaw / 2  # the chord of an arc points along the mean heading
    chord = d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid)
    half = np.abs(dyaw) / 2
    arc = np.where(half > 1e-9, half / np.where(half > 1e-9, np.sin(half), 1.0), 1.0)
    return np.stack([chord * arc / dt, omega], 1)


def _write(reader, conns: dict, index: _Index, plan: _Plan, todo: list[int], topics: BagTopics, rig: CameraRig,
           out: Path, manifest: dict, bag: Path, tick: Callable[[int], None]) -> int:
    """The second pass: decode the images the pending episodes take, and write each episode once it is whole."""
    import cv2

    image_topics = [*topics.cameras, *topics.depth]
    wants: dict[tuple[str, int], list[tuple[int, int]]] = {}  # (topic, message) -> [(run, frame)]
    for r in todo:
        a, b = plan.runs[r]
        for topic in image_topics:
            for f, m in enumerate(plan.pick[topic][a:b]):
                wants.setdefault((topic, int(m)), []).append((r, f))
    arrays: dict[int, dict[str, np.ndarray]] = {}
    left = {r: (plan.runs[r][1] - plan.runs[r][0]) * len(image_topics) for r in todo}
    counter = {t: 0 for t in conns}
    written = 0
    size = (rig.width, rig.height)
    cam_of = {t: i for i, t in enumerate(topics.cameras)}
    depth_of = {t: i for i, t in enumerate(topics.depth)}
    every = [c for t in image_topics for c in conns[t]]
    for k, (conn, _t, raw) in enumerate(reader.messages(connections=every)):
        topic = conn.topic
        m = counter[topic]
        counter[topic] += 1
        if k % 200 == 0:
            tick(k)
        slots = wants.pop((topic, m), None)
        if not slots:
            continue
        msg = reader.deserialize(raw, conn.msgtype)
        try:
            if topic in cam_of:
                img = image_rgb(msg)
                value = img if img.shape[:2] == (rig.height, rig.width) else cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            else:
                d = depth_m(msg)
                value = d if d.shape == (rig.height, rig.width) else cv2.resize(d, size, interpolation=cv2.INTER_NEAREST)
        except ValueError as e:
            raise ValueError(f"{bag}: {topic}, message {m}: {e}") from None
        for r, f in slots:
            a, b = plan.runs[r]
            if r not in arrays:
                arrays[r] = {"images": np.zeros((b - a, rig.cameras, rig.height, rig.width, 3), np.uint8)}
                if topics.depth:
                    arrays[r]["depth"] = np.zeros((b - a, rig.cameras, rig.height, rig.width), np.float32)
            if topic in cam_of:
                arrays[r]["images"][f, cam_of[topic]] = value
            else:
                arrays[r]["depth"][f, depth_of[topic]] = value
            left[r] -= 1
            if left[r] == 0:
                _save(r, arrays.pop(r), index, plan, topics, out, manifest, bag)
                written += 1
    if any(v > 0 for v in left.values()):
        raise ValueError(f"{bag}: the bag changed while it was read (images missing on the second pass)")
    return written


def _save(r: int, arrays: dict, index: _Index, plan: _Plan, topics: BagTopics, out: Path, manifest: dict,
          bag: Path) -> None:
    a, b = plan.runs[r]
    odom_i = plan.pick[topics.odom]
    pose = index.odom[odom_i[a:b]]
    times = plan.ticks[a:b]
    if index.cmd is not None and topics.cmd:
        executed = index.cmd[plan.pick[topics.cmd][a:b]]
    else:  # the motion to the next tick's pose (`_plan` kept that tick out of the run)
        nxt = index.odom[odom_i[a : b + 1]]
        executed = odometry_actions(nxt, index.stamps[topics.odom][odom_i[a : b + 1]])
    inv_depth = None
    if "depth" in arrays:
        inv_depth = np.stack([pooled_inverse_depth(d) for d in arrays["depth"]])
    ep = Episode(images=arrays["images"], executed=executed.astype(np.float32), pose=pose, t=times,
                 inv_depth=inv_depth, meta={"source": "bag", "bag": bag.name, "run": r, "start_s": float(times[0]),
                                            "frames": b - a})
    name = f"episodes/ep_{r:06d}.npz"
    digest = save_episode(out / name, ep)
    manifest["episodes"].append({"index": r, "file": name, "frames": b - a, "sha256": digest,
                                 "start_s": float(times[0])})
    manifest["episodes"].sort(key=lambda e: e["index"])
    write_manifest(out, manifest)
