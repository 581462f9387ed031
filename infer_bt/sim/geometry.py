"""Vectorised 2D intersection and distance kernels shared by the renderer and collision checks.

All functions take many rays / many primitives at once and return dense ``[R, N]`` arrays; ``inf`` marks a miss.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-9


def ray_segment_hits(
    origin: np.ndarray, dirs: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Intersect rays from one origin with line segments.

    Args:
        origin: ``(2,)`` ray origin.
        dirs: ``(R, 2)`` unit ray directions.
        a: ``(S, 2)`` segment start points.
        b: ``(S, 2)`` segment end points.

    Returns:
        ``(t, u)``: ``t[r, s]`` the distance along ray ``r`` to segment ``s`` (``inf`` on a miss or behind the
        origin) and ``u[r, s]`` the hit position along the segment in ``[0, 1]``.
    """
    e = b - a  # (S, 2)
    w = a - origin  # (S, 2)
    dx = dirs[:, 0:1]
    dy = dirs[:, 1:2]
    # in place where an (R, S) temporary would be made and dropped: the same values in about half the time
    denom = dx * e[None, :, 1]
    denom -= dy * e[None, :, 0]  # cross(d, e)
    cross_we = w[:, 0] * e[:, 1] - w[:, 1] * e[:, 0]  # (S,)
    u = w[None, :, 0] * dy
    u -= w[None, :, 1] * dx  # cross(w, d), (R, S)
    miss = np.abs(denom) < _EPS  # parallel
    np.copyto(denom, 1.0, where=miss)
    t = cross_we[None, :] / denom
    u /= denom
    miss |= t <= 0.0
    miss |= u < 0.0
    miss |= u > 1.0
    np.copyto(t, np.inf, where=miss)
    return t, u


def ray_circle_hits(
    origin: np.ndarray, dirs: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> np.ndarray:
    """Distance along each ray to the first crossing of each circle (``inf`` on a miss).

    A ray starting inside a circle hits it at distance ~0 (the camera is inside the object).

    Args:
        origin: ``(2,)`` ray origin.
        dirs: ``(R, 2)`` unit ray directions.
        centres: ``(C, 2)`` circle centres.
        radii: ``(C,)`` circle radii.
    """
    f = centres - origin  # (C, 2)
    b = dirs @ f.T  # (R, C)
    c = np.einsum("ij,ij->i", f, f) - radii**2  # (C,)
    disc = b * b - c[None, :]
    sq = np.sqrt(np.maximum(disc, 0.0))
    t_near = b - sq
    inside = c[None, :] < 0.0
    t = np.where(inside, 1e-3, t_near)
    miss = (disc < 0.0) | ((t_near <= 0.0) & ~inside)
    return np.where(miss, np.inf, t)


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance from point ``p (2,)`` to each segment ``a[i]–b[i]`` (``(S,)``)."""
    e = b - a
    ee = np.einsum("ij,ij->i", e, e)
    t = np.clip(np.einsum("ij,ij->i", p - a, e) / np.maximum(ee, _EPS), 0.0, 1.0)
    closest = a + t[:, None] * e
    return np.linalg.norm(p - closest, axis=1)


def points_segments_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances ``[P, S]`` from points ``p (P, 2)`` to segments ``a–b (S, 2)``."""
    e = b - a  # (S, 2)
    ee = np.maximum(np.einsum("ij,ij->i", e, e), _EPS)
    ap = p[:, None, :] - a[None, :, :]  # (P, S, 2)
    t = np.clip(np.einsum("psk,sk->ps", ap, e) / ee[None, :], 0.0, 1.0)
    d = ap - t[..., None] * e[None, :, :]
    return np.sqrt(np.einsum("psk,psk->ps", d, d))


def box_segments(cx: float, cy: float, length: float, width: float, yaw: float) -> np.ndarray:
    """The four faces of an oriented rectangle as ``(4, 2, 2)`` segment endpoints (counter-clockwise)."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    corners = local @ rot.T + np.array([cx, cy])
    return np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
