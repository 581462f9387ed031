"""Training the free-space net: the `ProximityNet` architecture taught the range to the nearest surface per cell
from the poses a recovery puts the robot in — off the path centre, turned away from the route, close to walls and
clutter — for the guard on the tree's own motions (`ood.proximity_ranges`).

The proximity net beside the detector learns nearness only from the path centre, facing along the route, and reads
a wall 0.9 m away obliquely as 0.55 m; a guard reading that would stop every sidestep beside a corridor wall.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..sim.world import ROBOT_RADIUS
from .proximity import depth_frames

RANGE_CAP = 4.0  # m⁻¹: nearest readable range 0.25 m, inside any clearance the guard uses


def free_space_frames(episodes: int, seed: int = 0, steps: int = 160, every: int = 4, length_m: float = 40.0,
                      rig=None, on_progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames with inverse-depth labels (capped at `RANGE_CAP`) at poses scattered round expert drives in
    training-split worlds: at each sampled pose, a random offset across the path (to within 0.1 m of its edge) and a
    heading up to ±75° off the route; one frame as it is and one with 1-3 random static objects 0.3-2.5 m away.
    Poses inside something are skipped. Deterministic for a seed.

    Returns:
        (images ``uint8 [N, 3, H, W, 3]``, inverse depth per cell ``float16 [N, 3, h, w]``).
    """
    return depth_frames(episodes, seed, 20_000, 78, off_centre_pose, (0.3, 2.5), RANGE_CAP, steps, every, length_m,
                        rig, on_progress)


def off_centre_pose(robot, rng: np.random.Generator) -> np.ndarray | None:
    """A pose across the path from where the robot is, turned off the route; None when it is inside something."""
    route = robot.world.route
    idx, s, _ = route.project(robot.pose[:2])
    reach = max(float(route.half_width[idx]) - ROBOT_RADIUS - 0.1, 0.0)
    pose = route.pose_at(s, float(rng.uniform(-reach, reach)))
    pose[2] += np.radians(rng.uniform(-75, 75))
    return pose if robot.world.collision(pose[:2], ROBOT_RADIUS) is None else None
