"""A route file: the path a mission's legs follow, as waypoints in the robot's odometry frame.

What a real robot is given in place of the simulator's world: where it goes, not what is around it. YAML::

    frame: odom              # the robot's odometry frame: metres, the robot at the origin facing +x at the start
    half_width_m: 1.0        # how far either side of the path the way is (a leg's waypoint must lie within it)
    waypoints:               # at least two; the route runs through them in order
      - [0.0, 0.0]
      - [12.0, 0.0]
      - [12.0, 9.0]
    goal_views: views        # optional, for a goal-conditioned policy: a folder of goal views (`read_goal_views`)

or CSV, one ``x,y`` per line (a header line ``x,y`` is allowed), with the default half-width. The polyline is
sampled every `sim.route.DS` metres into the same `Route` the simulator builds, so legs, the leg path, `RouteTurns`
and a pass along the route read it the same way. Bad input is one line naming the file, the line and the field.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..sim.route import DS, LEAD_M, Route
from ..specfile import SpecError, finite_number, read_capped, read_yaml

DEFAULT_HALF_WIDTH_M = 1.0
MAX_WAYPOINTS = 100_000
MAX_ROUTE_M = 50_000.0


def read_route_file(path: str | Path) -> Route:
    """The route a file describes (YAML, or CSV by its ``.csv`` suffix).

    Raises:
        SpecError: the file, the line and the field of the first bad value.
    """
    path = Path(path)
    lines: dict = {}
    if path.suffix.lower() == ".csv":
        points, half = _read_csv(path), DEFAULT_HALF_WIDTH_M
    else:
        data, lines = read_yaml(path)
        if not isinstance(data, dict):
            raise SpecError(path, 1, None, "a route file is a mapping with waypoints:")
        unknown = sorted(set(map(str, data)) - {"frame", "half_width_m", "waypoints", "goal_views"})
        if unknown:
            raise SpecError(path, lines.get((unknown[0],)), unknown[0], "unknown field (fields: frame, half_width_m, "
                            "waypoints, goal_views)")
        if data.get("frame", "odom") != "odom":
            raise SpecError(path, lines.get(("frame",)), "frame", "only odom (the robot's odometry frame) is supported")
        half = data.get("half_width_m", DEFAULT_HALF_WIDTH_M)
        if isinstance(half, bool) or not finite_number(half) or not 0.1 <= float(half) <= 50.0:
            raise SpecError(path, lines.get(("half_width_m",)), "half_width_m", "must be a number from 0.1 to 50 (m)")
        raw = data.get("waypoints")
        if not isinstance(raw, list):
            raise SpecError(path, lines.get(("waypoints",)), "waypoints", "required: a list of [x, y] points")
        points = []
        for i, wp in enumerate(raw[:MAX_WAYPOINTS + 1]):
            ok = isinstance(wp, list) and len(wp) == 2 and all(
                not isinstance(c, bool) and finite_number(c) and abs(float(c)) <= MAX_ROUTE_M for c in wp)
            if not ok:
                raise SpecError(path, lines.get(("waypoints", i)), f"waypoints.{i}", "must be [x, y] in metres")
            points.append((float(wp[0]), float(wp[1])))
        half = float(half)
    return route_from_waypoints(np.array(points, float).reshape(-1, 2), half, path, lines)


def _read_csv(path: Path) -> list[tuple[float, float]]:
    try:
        text = read_capped(path, 16_000_000).decode("utf-8", "replace")
    except ValueError as e:
        raise SpecError(path, None, None, str(e)) from None
    points = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#") or (n == 1 and line.replace(" ", "").lower() == "x,y"):
            continue
        parts = line.split(",")
        try:
            x, y = (float(v) for v in parts)
        except ValueError:
            raise SpecError(path, n, "x,y", f"{line[:40]!r} is not two numbers") from None
        if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > MAX_ROUTE_M:
            raise SpecError(path, n, "x,y", "must be finite metres")
        points.append((x, y))
        if len(points) > MAX_WAYPOINTS:
            raise SpecError(path, n, None, f"more than {MAX_WAYPOINTS} waypoints")
    return points


def route_from_waypoints(points: np.ndarray, half_width_m: float = DEFAULT_HALF_WIDTH_M,
                         path: str | Path = "route", lines: dict | None = None) -> Route:
    """A `Route` through ``points`` ``(N, 2)`` in order, sampled every `DS` m, with `LEAD_M` of straight lead-in and
    lead-out (the leg path reaches a little before the start and past the end)."""
    lines = lines or {}
    if len(points) < 2:
        raise SpecError(path, lines.get(("waypoints",)), "waypoints", "give at least two waypoints")
    seg_len = np.hypot(*np.diff(points, axis=0).T)
    if np.any(seg_len < 1e-6):
        i = int(np.argmax(seg_len < 1e-6)) + 1
        raise SpecError(path, lines.get(("waypoints", i)), f"waypoints.{i}", "repeats the waypoint before it")
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    length = float(cum[-1])
    if length > MAX_ROUTE_M:
        raise SpecError(path, lines.get(("waypoints",)), "waypoints", f"the route is longer than {MAX_ROUTE_M:g} m")
    s = np.arange(-LEAD_M, length + LEAD_M + DS / 2, DS)
    inside = np.clip(s, 0.0, length)
    pts = np.stack([np.interp(inside, cum, points[:, 0]), np.interp(inside, cum, points[:, 1])], axis=1)
    first = math.atan2(*(points[1] - points[0])[::-1])
    last = math.atan2(*(points[-1] - points[-2])[::-1])
    before, after = s < 0, s > length
    pts[before] = points[0] + np.outer(s[before], [math.cos(first), math.sin(first)])
    pts[after] = points[-1] + np.outer(s[after] - length, [math.cos(last), math.sin(last)])
    d = np.gradient(pts, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    n = len(s)
    return Route(pts=pts, s=s, heading=heading, seg=np.zeros(n, int), half_width=np.full(n, half_width_m),
                 segments=[], bounds=[(0.0, length)], length=length)


def goal_views_folder(path: str | Path) -> Path | None:
    """The goal-view folder a YAML route file names (resolved against the file's folder), or None."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return None
    data, lines = read_yaml(path)
    folder = data.get("goal_views") if isinstance(data, dict) else None
    if folder is None:
        return None
    if not isinstance(folder, str) or not (path.parent / folder).is_dir():
        raise SpecError(path, lines.get(("goal_views",)), "goal_views", f"{folder!r} is not a folder of goal views")
    return path.parent / folder


VIEW_POSE_COLUMNS = ("x_m", "y_m", "yaw_rad")


def read_goal_views(folder: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A route's goal views, as GNM's topological maps keep them: ``views.csv`` in route order, each line a view's
    route distance and its camera images (PNG or JPEG, in the folder). Either lines ``s_m,left,middle,right`` (three
    cameras), or a header naming the columns: ``s_m``, optionally the view's odometry pose ``x_m,y_m,yaw_rad``
    (what `infer-bt make-route` writes), then one column per camera (three, or one).
    Returns (images ``uint8 [G, C, H, W, 3]`` RGB, route distance ``[G]``).

    Raises:
        SpecError: the line of a bad entry, or an image that cannot be read.
    """
    views, dists, _ = read_goal_view_table(folder)
    return views, dists


def read_goal_view_table(folder: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """`read_goal_views`, with each view's odometry pose ``[G, 3]`` when the table gives them (else None)."""
    import cv2

    folder = Path(folder)
    index = folder / "views.csv"
    try:
        text = read_capped(index, 16_000_000).decode("utf-8", "replace")
    except ValueError as e:
        raise SpecError(index, None, None, str(e)) from None
    views: list[np.ndarray] = []
    dists: list[float] = []
    poses: list[tuple[float, ...]] = []
    columns = ["s_m", "left", "middle", "right"]
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [x.strip() for x in line.split(",")]
        if not views and not dists and parts[0].lower() == "s_m":
            columns = [p.lower() for p in parts]
            has_pose = tuple(columns[1:4]) == VIEW_POSE_COLUMNS
            n_cams = len(columns) - (4 if has_pose else 1)
            if n_cams not in (1, 3) or len(set(columns)) != len(columns):
                raise SpecError(index, n, "header", "s_m, optionally x_m,y_m,yaw_rad, then one column per camera "
                                "(three, or one)")
            continue
        has_pose = tuple(columns[1:4]) == VIEW_POSE_COLUMNS
        numbers = 4 if has_pose else 1
        try:
            values = [float(x) for x in parts[:numbers]]
            if len(parts) != len(columns) or not all(math.isfinite(v) for v in values) or (
                    dists and values[0] <= dists[-1]):
                raise ValueError
        except ValueError:
            raise SpecError(index, n, ",".join(columns), "a route distance, increasing, "
                            + ("the view's pose, " if has_pose else "") + "and an image file per camera") from None
        cams = []
        for name in parts[numbers:]:
            img = cv2.imread(str(folder / name), cv2.IMREAD_COLOR) if (folder / name).is_file() else None
            if img is None:
                raise SpecError(index, n, name, "not a readable image in the folder")
            cams.append(img[..., ::-1])
        if len({c.shape for c in cams}) != 1 or (views and cams[0].shape != views[0][0].shape):
            raise SpecError(index, n, None, "every goal view's images must have one size")
        views.append(np.stack(cams))
        dists.append(values[0])
        if has_pose:
            poses.append(tuple(values[1:]))
    if not views:
        raise SpecError(index, None, None, "no goal views")
    return (np.stack(views).astype(np.uint8), np.array(dists, np.float32),
            np.array(poses, float) if poses else None)


VIEW_OFF_ROUTE_M = 1.0  # how far a goal view's pose may lie beyond the route's half-width, or from its route distance


def check_goal_view_poses(route: Route, s: np.ndarray, poses: np.ndarray, folder: str | Path) -> None:
    """Each goal view's pose lies on the route, at its route distance (within `VIEW_OFF_ROUTE_M`): the views and
    the waypoints are of one drive, in one frame. Raises `SpecError` naming the view's line in ``views.csv``."""
    for i, (s_m, p) in enumerate(zip(s, poses)):
        k, s_p, lateral = route.project(np.asarray(p[:2], float))
        if abs(lateral) > float(route.half_width[k]) + VIEW_OFF_ROUTE_M or abs(s_p - float(s_m)) > VIEW_OFF_ROUTE_M:
            raise SpecError(Path(folder) / "views.csv", None, f"view {i}", f"its pose ({p[0]:.1f}, {p[1]:.1f}) is "
                            f"{abs(lateral):.1f} m off the route at {s_p:.1f} m, not at its s_m {float(s_m):.1f} m: "
                            "the views and the waypoints are not of one drive")


def goal_views_between(images: np.ndarray, s: np.ndarray):
    """A runner's ``goal_views(every_m, start_m, end_m)`` over recorded views: those after ``start_m`` up to
    ``end_m``, the last one always included (the spacing is the recording's)."""

    def chain(every_m: float, start_m: float, end_m: float) -> tuple[np.ndarray, np.ndarray]:
        keep = (s > start_m + 1e-6) & (s <= end_m + 1e-6)
        if not keep.any():
            keep = s >= min(float(s[-1]), end_m) - 1e-6
        return images[keep], s[keep]

    return chain
