"""The leg's path as the tree sees it: a polyline of the route the mission gives (``/leg_path``, written by the
runner at each leg's start), with where the robot is along it and where it leads.

The heatmap says where the trouble is, not where the way goes. At clutter by a corner both sides can look passable
and only one leads on: `RouteTurns` asks which way the path bends ahead, and a sidestep's pass can follow the path
(`LegPath.bearing_ahead` at the lane's offset) instead of a fixed heading. Only the mission's route and odometry are read here, never
the simulator's obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LegPath:
    """An ``(N, 2)`` polyline with its arc length."""

    pts: np.ndarray
    s_at: np.ndarray

    @classmethod
    def of(cls, pts) -> "LegPath":
        pts = np.asarray(pts, float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise ValueError(f"a leg path is at least two (x, y) points, not an array of shape {pts.shape}")
        seg = np.diff(pts, axis=0)
        return cls(pts, np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))]))

    def __post_init__(self) -> None:
        # the segments and their squared lengths, once: `locate` runs several times a tick
        seg = np.diff(self.pts, axis=0)
        object.__setattr__(self, "_seg", seg)
        object.__setattr__(self, "_seg_len2", np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-12))

    def locate(self, xy) -> tuple[float, float]:
        """Arc length of the path's point nearest ``xy``, and the signed offset of ``xy`` from it (left positive)."""
        xy = np.asarray(xy, float)[:2]
        a, seg, seg_len2 = self.pts[:-1], self._seg, self._seg_len2
        # np.minimum / np.maximum, not np.clip: the same values, without np.clip's dispatch, a large share of a call
        t = np.minimum(np.maximum(np.einsum("ij,ij->i", xy - a, seg) / seg_len2, 0.0), 1.0)
        near = a + t[:, None] * seg
        i = int(np.argmin(np.hypot(*(near - xy).T)))
        d = xy - near[i]
        lateral = float(seg[i, 0] * d[1] - seg[i, 1] * d[0]) / np.sqrt(seg_len2[i])
        return float(self.s_at[i] + t[i] * np.sqrt(seg_len2[i])), lateral

    def point(self, s: float, lateral: float = 0.0) -> np.ndarray:
        """The path's point at arc length ``s`` (clamped to the ends), shifted ``lateral`` to its left."""
        s = min(max(float(s), 0.0), float(self.s_at[-1]))
        i = min(max(int(np.searchsorted(self.s_at, s, side="right")) - 1, 0), len(self.pts) - 2)
        tangent = self.pts[i + 1] - self.pts[i]
        tangent = tangent / max(float(np.hypot(*tangent)), 1e-12)
        p = self.pts[i] + tangent * (s - self.s_at[i])
        return p + lateral * np.array([-tangent[1], tangent[0]])

    def bearing_to(self, pose, target) -> float:
        """Bearing (radians, left positive, −π … π) of ``target`` from ``pose`` (x, y, yaw)."""
        d = np.asarray(target, float) - np.asarray(pose, float)[:2]
        return math.remainder(math.atan2(d[1], d[0]) - float(pose[2]), math.tau)

    def bearing_ahead(self, pose, ahead_m: float, lateral: float = 0.0) -> float:
        """Bearing from ``pose`` to the point ``ahead_m`` along the path past the one nearest the robot, shifted
        ``lateral`` to the path's left (the path's last point when it ends sooner)."""
        s, _ = self.locate(pose)
        return self.bearing_to(pose, self.point(s + ahead_m, lateral))
