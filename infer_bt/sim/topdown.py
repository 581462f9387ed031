"""Top-down maps of a world (walls, obstacles, path, pedestrians, robot, failure sites) drawn with OpenCV."""

from __future__ import annotations

import cv2
import numpy as np

from .route import PATH_HALF_WIDTH
from .world import PEDESTRIAN_RADIUS, ROBOT_RADIUS, Kind, World

_BG = (236, 236, 232)
_KIND_BGR = {
    Kind.WALL: (90, 90, 90), Kind.DOOR: (60, 80, 120), Kind.FACADE: (110, 110, 130), Kind.HEDGE: (60, 120, 60),
    Kind.CLUTTER: (180, 120, 60), Kind.BENCH: (60, 100, 150), Kind.PILLAR: (130, 130, 130), Kind.TREE: (40, 90, 40),
    Kind.BUSH: (70, 150, 70), Kind.BARRIER: (40, 40, 230), Kind.FAILURE_CLUTTER: (40, 40, 230),
}


class MapView:
    """Maps world metres to image pixels for a window ``centre ± half_m`` (y up)."""

    def __init__(self, centre: np.ndarray, half_m: float, size_px: int):
        self.centre = np.asarray(centre, float)
        self.scale = size_px / (2.0 * half_m)
        self.size = size_px

    def px(self, xy: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(xy)
        u = (xy[:, 0] - self.centre[0]) * self.scale + self.size / 2
        v = self.size / 2 - (xy[:, 1] - self.centre[1]) * self.scale
        return np.round(np.stack([u, v], axis=1) * 16).astype(np.int32)  # 4 fractional bits for cv2 shift=4


def draw_map(
    world: World,
    centre: np.ndarray,
    half_m: float,
    size_px: int = 480,
    robot_pose: np.ndarray | None = None,
    pedestrians: list[np.ndarray] | None = None,
    trajectory: np.ndarray | None = None,
    markers: list[tuple[np.ndarray, tuple[int, int, int]]] | None = None,
) -> np.ndarray:
    """Draw a square BGR map of ``world`` around ``centre``."""
    view = MapView(centre, half_m, size_px)
    img = np.full((size_px, size_px, 3), _BG, np.uint8)
    lw = max(1, int(round(view.scale * 0.08)))
    path_w = max(1, int(round(2 * PATH_HALF_WIDTH * view.scale)))
    cv2.polylines(img, [view.px(world.route.pts)], False, (120, 200, 230), path_w, cv2.LINE_AA, shift=4)
    for kind, bgr in _KIND_BGR.items():
        m = world.seg_kind == int(kind)
        if m.any():
            a, b = view.px(world.seg_a[m]), view.px(world.seg_b[m])
            thick = lw * 3 if kind in (Kind.BARRIER, Kind.FAILURE_CLUTTER) else lw
            for p, q in zip(a, b):
                cv2.line(img, tuple(p), tuple(q), bgr, thick, cv2.LINE_AA, shift=4)
        m = world.cyl_kind == int(kind)
        for c, r in zip(view.px(world.cyl_c[m]), world.cyl_r[m]):
            cv2.circle(img, tuple(c), max(1, int(r * view.scale)) * 16, bgr, -1, cv2.LINE_AA, shift=4)
    for site in world.sites:
        c = view.px(np.array(site["xy"]))[0]
        cv2.drawMarker(img, tuple(c // 16), (0, 0, 200), cv2.MARKER_TILTED_CROSS, max(8, int(view.scale)), 2)
    if trajectory is not None and len(trajectory) > 1:
        cv2.polylines(img, [view.px(trajectory)], False, (200, 60, 30), max(1, lw), cv2.LINE_AA, shift=4)
    for xy, bgr in markers or []:
        cv2.circle(img, tuple(view.px(xy)[0]), 5 * 16, bgr, 2, cv2.LINE_AA, shift=4)
    for p in pedestrians or []:
        cv2.circle(img, tuple(view.px(p)[0]), max(2, int(PEDESTRIAN_RADIUS * view.scale)) * 16, (180, 60, 200), -1, cv2.LINE_AA, shift=4)
    if robot_pose is not None:
        c = view.px(robot_pose[:2])[0]
        r = max(3, int(ROBOT_RADIUS * view.scale))
        cv2.circle(img, tuple(c), r * 16, (200, 60, 30), -1, cv2.LINE_AA, shift=4)
        tip = view.px(robot_pose[:2] + 0.8 * np.array([np.cos(robot_pose[2]), np.sin(robot_pose[2])]))[0]
        cv2.line(img, tuple(c), tuple(tip), (200, 60, 30), 2, cv2.LINE_AA, shift=4)
        # the cameras' 140° field of view
        for a in (np.deg2rad(70), -np.deg2rad(70)):
            e = view.px(robot_pose[:2] + 3.0 * np.array([np.cos(robot_pose[2] + a), np.sin(robot_pose[2] + a)]))[0]
            cv2.line(img, tuple(c), tuple(e), (200, 160, 130), 1, cv2.LINE_AA, shift=4)
    return img
