"""Is there a collision-free way from A to B? A flood fill over the world's occupancy grid.

Used to verify injected failures: a dead end must leave no way on; a local minimum must leave one.
"""

from __future__ import annotations

import cv2
import numpy as np

from .world import COLLISION_HEIGHT, ROBOT_RADIUS, World


def occupancy(world: World, res: float = 0.05, radius: float = ROBOT_RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy grid (uint8, 1 = the robot's centre cannot be there) and its origin; obstacles inflated by ``radius``."""
    lo = world.floor.origin  # type: ignore[union-attr]
    shape = world.floor.material.shape  # type: ignore[union-attr]
    grid = np.zeros(shape, np.uint8)
    thick = max(1, int(np.ceil(2 * radius / res)))
    ground = world.seg_z[:, 0] < COLLISION_HEIGHT
    a = np.round((world.seg_a[ground] - lo) / res * 16).astype(np.int32)
    b = np.round((world.seg_b[ground] - lo) / res * 16).astype(np.int32)
    for p, q in zip(a, b):
        cv2.line(grid, tuple(p), tuple(q), 1, thick, cv2.LINE_8, shift=4)
    cg = world.cyl_z[:, 0] < COLLISION_HEIGHT
    for c, r in zip(world.cyl_c[cg], world.cyl_r[cg]):
        centre = tuple(np.round((c - lo) / res * 16).astype(np.int32))
        cv2.circle(grid, centre, int(np.ceil((r + radius) / res)) * 16, 1, -1, cv2.LINE_8, shift=4)
    return grid, lo


def reachable(world: World, start: np.ndarray, goal: np.ndarray, res: float = 0.05) -> bool:
    """True when a disc of the robot's radius can move from ``start`` to ``goal`` without touching anything."""
    grid, lo = occupancy(world, res)
    s = tuple(((np.asarray(start) - lo) / res).astype(int))
    g = tuple(((np.asarray(goal) - lo) / res).astype(int))
    if grid[s[1], s[0]] or grid[g[1], g[0]]:
        return False
    mask = np.zeros((grid.shape[0] + 2, grid.shape[1] + 2), np.uint8)
    fill = grid.copy()
    cv2.floodFill(fill, mask, s, 2, flags=4)
    return bool(fill[g[1], g[0]] == 2)
