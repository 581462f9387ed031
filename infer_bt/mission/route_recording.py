"""A route folder from one recorded drive: what a goal-conditioned policy follows on a robot, GNM's topological map.

``make_route`` reads a drive (an episode of a dataset, or every episode an imported bag gave, in order: one drive
in one odometry frame) and writes::

    OUT/route.yaml          frame: odom, half_width_m, the waypoints every 0.5 m of the drive, goal_views: views
    OUT/views/views.csv     s_m,x_m,y_m,yaw_rad,<camera>...: a goal view every ``every_m`` of the drive, and its end
    OUT/views/0000_left.png each view's camera images (PNG: lossless)

The frame is the drive's odometry moved so that the drive starts at the origin facing +x, the route file's frame
(`route_file`): a robot that starts where the drive did follows it. Each view's route distance is its pose
projected on the route the waypoints make, so the runner's goal chain and the legs agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.episodes import Episode
from ..output_files import write_atomic
from .route_file import DEFAULT_HALF_WIDTH_M, route_from_waypoints

WAYPOINT_STEP_M = 0.5
CAMERA_NAMES = {3: ("left", "middle", "right"), 1: ("camera",)}


@dataclass
class RouteMade:
    """What `make_route` wrote."""

    folder: Path
    length_m: float
    waypoints: int
    views: int


def drive_poses(episodes: list[Episode]) -> tuple[np.ndarray, np.ndarray]:
    """The drive's frames ``[T, C, H, W, 3]`` and poses ``[T, 3]``, moved to start at the origin facing +x."""
    images = np.concatenate([e.images[..., :3] for e in episodes])
    pose = np.concatenate([np.asarray(e.pose, float) for e in episodes])
    x0, y0, yaw0 = pose[0]
    c, s = math.cos(-yaw0), math.sin(-yaw0)
    d = pose[:, :2] - (x0, y0)
    rel = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1],
                           (pose[:, 2] - yaw0 + np.pi) % (2 * np.pi) - np.pi])
    return images, rel


def make_route(episodes: list[Episode], out: str | Path, every_m: float = 2.0,
               half_width_m: float = DEFAULT_HALF_WIDTH_M) -> RouteMade:
    """Write the route folder of the drive ``episodes`` into ``out`` (created; it must not hold a route already).

    Raises:
        ValueError: a drive too short for a route or for one goal view, or an ``out`` that holds one.
    """
    import cv2

    out = Path(out)
    if (out / "route.yaml").exists():
        raise ValueError(f"{out}: holds a route already; choose another folder")
    if not episodes:
        raise ValueError("no episodes: a route needs a drive")
    images, pose = drive_poses(episodes)
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pose[:, :2], axis=0).T))])
    if travelled[-1] < max(every_m, 1.0):
        raise ValueError(f"the drive covers {travelled[-1]:.1f} m: too short for a route with a view every "
                         f"{every_m:g} m")
    keep = [0]
    for i in range(1, len(pose)):
        if travelled[i] - travelled[keep[-1]] >= WAYPOINT_STEP_M:
            keep.append(i)
    if travelled[-1] - travelled[keep[-1]] > 1e-3:
        keep.append(len(pose) - 1)
    waypoints = pose[keep, :2]
    route = route_from_waypoints(waypoints, half_width_m, out / "route.yaml")
    marks = np.arange(every_m, travelled[-1] + 1e-9, every_m)
    frames = sorted({int(np.searchsorted(travelled, m)) for m in marks} | {len(pose) - 1})
    names = CAMERA_NAMES.get(images.shape[1], tuple(f"camera{k}" for k in range(images.shape[1])))
    rows, last_s = [], -math.inf
    views = out / "views"
    for n, f in enumerate(frames):
        _, s_m, _ = route.project(pose[f, :2])
        if s_m <= last_s + 1e-3:  # a view that does not move on along the route (the drive stood or reversed)
            continue
        files = []
        for name, img in zip(names, images[f]):
            file = f"{n:04d}_{name}.png"
            ok, buf = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]))
            if not ok:
                raise ValueError(f"{views / file}: cannot encode")
            write_atomic(views / file, buf.tobytes())
            files.append(file)
        x, y, yaw = pose[f]
        rows.append(f"{s_m:.3f},{x:.4f},{y:.4f},{yaw:.5f}," + ",".join(files))
        last_s = s_m
    write_atomic(views / "views.csv", "s_m,x_m,y_m,yaw_rad," + ",".join(names) + "\n" + "\n".join(rows) + "\n")
    text = ["# made by `infer-bt make-route` from a recorded drive: the odometry frame, starting at the origin facing +x",
            "frame: odom", f"half_width_m: {half_width_m:g}", "goal_views: views", "waypoints:"]
    text += [f"  - [{x:.4f}, {y:.4f}]" for x, y in waypoints]
    write_atomic(out / "route.yaml", "\n".join(text) + "\n")
    return RouteMade(out, float(route.length), len(waypoints), len(rows))
