"""Where the given route lies in the robot's odometry frame, kept as the robot drives: what a robot can really do.

The tree reads its pose from odometry (``/pose``), and odometry drifts: by 1-3 % of the distance driven and by a
slowly growing heading error. A route that is given in a map's frame, read against that pose, is soon metres off,
so the leg's end is missed and a pass along the route heads into a wall. `RouteTracker` keeps a rigid transform from
the odometry frame to the route's, and the runner hands the tree the leg's path and goal through it:

* with a localiser (``Observation.map_pose``), the transform follows the localiser's pose, gated: a jump of more
  than `GATE_M` is ignored until it has lasted `ACCEPT_JUMP_S` (a localiser's jumps are brief; a real shift is not);
* without one, by matching the odometry track to the route (ICP): the last `WINDOW_M` metres driven under the policy
  in distribution (the policy follows the path then) are fitted to the route's nearest points, and the transform
  moves halfway to the fit. Across the route, and at every bend along it too, the drift is taken out; along a
  straight stretch the distance along it is odometry's, within its scale error.

Nothing here reads the simulator: only the route as given, the odometry, and the localiser when there is one.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..recovery.leg_path import LegPath

GATE_M = 0.75  # a localiser's pose this far from the tracked one is an outlier ...
ACCEPT_JUMP_S = 3.0  # ... unless it stays there this long
LOCALISER_GAIN = 0.1  # share of the localiser's innovation taken per tick
SAMPLE_M = 0.5  # odometry track sample spacing for map matching
WINDOW_M = 25.0  # the track fitted
MIN_FIT_M = 8.0  # least track before a fit
FIT_EVERY_M = 2.0  # a fit each time the track grew this much
FIT_GAIN = 0.5  # share of the fit's correction taken
MAX_FIT_RMS_M = 1.2  # a fit whose track lies farther from the route than this (a detour) is not taken
MAX_TURN_PER_FIT = math.radians(5.0)


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


class RouteTracker:
    """The transform ``map = R(theta) · odom + t`` from the odometry frame to the route's.

    The transform starts as the identity: the robot is told where the route begins, so odometry starts there, in the
    route's frame.

    Args:
        route_pts: ``(N, 2)`` the route as given, in its own (map) frame, sampled every metre or so.
    """

    def __init__(self, route_pts: np.ndarray):
        self.path = LegPath.of(route_pts)
        self.theta = 0.0
        self.t = np.zeros(2)
        self.track: deque[np.ndarray] = deque(maxlen=int(WINDOW_M / SAMPLE_M))
        self._since_fit_m = 0.0
        self._outlier_s = 0.0
        self.fits = 0
        self.version = 0  # bumped whenever the transform moves

    # --- frames ---------------------------------------------------------------------------------------------
    def to_map(self, pose: np.ndarray) -> np.ndarray:
        xy = _rot(self.theta) @ np.asarray(pose[:2], float) + self.t
        return np.array([xy[0], xy[1], math.remainder(float(pose[2]) + self.theta, math.tau)])

    def to_odom(self, pose: np.ndarray) -> np.ndarray:
        xy = _rot(-self.theta) @ (np.asarray(pose[:2], float) - self.t)
        yaw = math.remainder(float(pose[2]) - self.theta, math.tau) if len(pose) > 2 else 0.0
        return np.array([xy[0], xy[1], yaw])

    def points_to_odom(self, pts: np.ndarray) -> np.ndarray:
        return (np.asarray(pts, float) - self.t) @ _rot(-self.theta).T

    # --- updates --------------------------------------------------------------------------------------------
    def update(self, odom: np.ndarray, map_pose: np.ndarray | None, following: bool, dt: float) -> bool:
        """One tick: the odometry pose, the localiser's pose (None: there is none), whether the policy is following
        the route in distribution now. Returns whether the transform moved."""
        if map_pose is not None:
            return self._localise(np.asarray(odom, float), np.asarray(map_pose, float), dt)
        return self._match(np.asarray(odom, float), following)

    def _set_from(self, odom: np.ndarray, map_pose: np.ndarray) -> None:
        """The transform that maps ``odom`` onto ``map_pose``."""
        self.theta = math.remainder(float(map_pose[2] - odom[2]), math.tau)
        self.t = map_pose[:2] - _rot(self.theta) @ odom[:2]
        self.version += 1

    def _localise(self, odom: np.ndarray, map_pose: np.ndarray, dt: float) -> bool:
        here = self.to_map(odom)
        innovation = map_pose - here
        innovation[2] = math.remainder(float(innovation[2]), math.tau)
        if float(np.hypot(*innovation[:2])) > GATE_M:
            self._outlier_s += dt
            if self._outlier_s < ACCEPT_JUMP_S:
                return False
            self._set_from(odom, map_pose)  # it stayed: the localiser is right and the track was not
            self._outlier_s = 0.0
            return True
        self._outlier_s = 0.0
        self._set_from(odom, here + LOCALISER_GAIN * innovation)
        return True

    def _match(self, odom: np.ndarray, following: bool) -> bool:
        if not following:
            return False
        if self.track and float(np.hypot(*(odom[:2] - self.track[-1]))) < SAMPLE_M:
            return False
        if self.track:
            self._since_fit_m += SAMPLE_M
        self.track.append(odom[:2].copy())
        if len(self.track) * SAMPLE_M < MIN_FIT_M or self._since_fit_m < FIT_EVERY_M:
            return False
        self._since_fit_m = 0.0
        return self._fit()

    def _fit(self) -> bool:
        """ICP of the track onto the route: three rounds of nearest points and a rigid fit; half the correction."""
        p = np.array(self.track)
        theta, t = self.theta, self.t.copy()
        rms = np.inf
        for _ in range(3):
            mapped = p @ _rot(theta).T + t
            q = np.array([self.path.point(self.path.locate(m)[0]) for m in mapped])
            pc, qc = p.mean(0), q.mean(0)
            h = (p - pc).T @ (q - qc)
            theta = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
            t = qc - _rot(theta) @ pc
            rms = float(np.sqrt(np.mean(np.sum((p @ _rot(theta).T + t - q) ** 2, axis=1))))
        if not np.isfinite(rms) or rms > MAX_FIT_RMS_M:
            return False
        turn = float(np.clip(math.remainder(theta - self.theta, math.tau), -MAX_TURN_PER_FIT, MAX_TURN_PER_FIT))
        new_theta = self.theta + FIT_GAIN * turn
        # the track's centroid lands halfway between where it is mapped now and where the fit puts it
        pc = p.mean(0)
        now, fitted = _rot(self.theta) @ pc + self.t, _rot(theta) @ pc + t
        self.theta = math.remainder(new_theta, math.tau)
        self.t = now + FIT_GAIN * (fitted - now) - _rot(self.theta) @ pc
        self.fits += 1
        self.version += 1
        return True
