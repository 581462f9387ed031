"""Where the given route lies in the robot's odometry frame, kept as the robot drives: what a robot can really do.

The tree reads its pose from odometry (``/pose``), and odometry drifts: by 1-3 % of the distance driven and by a
slowly growing heading error. A route that is given in a map's frame, read against that pose, is soon metres off,
so the leg's end is missed and a pass along the route heads into a wall. `RouteTracker` keeps a rigid transform from
the odometry frame to the route's, and the runner hands the tree the leg's path and goal through it:

* with a localiser (``Observation.map_pose``), the transform follows the localiser's pose, gated: a jump of more
  than `GATE_M` is ignored until it has lasted `ACCEPT_JUMP_S` (a localiser's jumps are brief; a real shift is not);
* without one, by matching the odometry track to the route (ICP): the last `WINDOW_M` metres driven under the policy
  in distribution (the policy follows the path then) are fitted to the route's nearest points, and the transform
  moves halfway to the fit. No fit is made while the latest few metres lie off the route as aligned now: the robot
  has left the path (the policy drifted off it after a sidestep), which drift between two fits (centimetres) never
  does. Across the route, and at every bend along it too, the drift is taken out; along a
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
OFF_PATH_M = 0.75  # the latest RECENT_M of track this far from the route (as aligned now), or DEPARTING_M farther
DEPARTING_M = 0.25  # than the rest of the track: the robot is leaving the path (the policy drifted off it after a
RECENT_M = 4.0  # sidestep), which drift between two fits never makes it do: no fit
REFIT_AFTER_M = 40.0  # ... unless none was taken for this far: then the alignment, not the robot, is off
BEND_SPREAD = 0.03  # a fitted track whose route directions spread this much (sin² 10°) fixes the distance along it
FIXED_ALONG_M = 0.5  # what is left of the error along the route after such a fit, or under a localiser


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


class RouteTracker:
    """The transform ``map = R(theta) · odom + t`` from the odometry frame to the route's.

    The transform starts as the identity: the robot is told where the route begins, so odometry starts there, in the
    route's frame.

    ``along_m`` is how far off along the route the tracked pose may be: it grows by ``scale_bound`` of each metre
    driven, and falls back to `FIXED_ALONG_M` when a fit spans a bend or the localiser is followed. The runner lets
    a leg end that much before its goal.

    Args:
        route_pts: ``(N, 2)`` the route as given, in its own (map) frame, sampled every metre or so.
        scale_bound: the odometry's scale error at worst (0.02: 2 % of the distance driven).
    """

    def __init__(self, route_pts: np.ndarray, scale_bound: float = 0.02):
        self.path = LegPath.of(route_pts)
        self.scale_bound = scale_bound
        self.along_m = 0.0
        self._since_fit_taken_m = 0.0
        self._last: np.ndarray | None = None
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
        odom = np.asarray(odom, float)
        if self._last is not None:
            step = float(np.hypot(*(odom[:2] - self._last[:2])))
            self.along_m += self.scale_bound * step
            self._since_fit_taken_m += step
        self._last = odom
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
        self.along_m = min(self.along_m, FIXED_ALONG_M)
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
        mapped = p @ _rot(self.theta).T + self.t
        nearest = np.array([self.path.point(self.path.locate(m)[0]) for m in mapped])
        off = np.hypot(*(nearest - mapped).T)
        k = int(RECENT_M / SAMPLE_M)
        slack = self.along_m if _bends(nearest) else 0.0  # at a bend the error along the route shows across it
        leaving = off[-k:].mean() > OFF_PATH_M + slack or off[-k:].mean() > off[:-k].mean() + DEPARTING_M + slack
        if leaving and self._since_fit_taken_m < REFIT_AFTER_M:
            return False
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
        self._since_fit_taken_m = 0.0
        turn = float(np.clip(math.remainder(theta - self.theta, math.tau), -MAX_TURN_PER_FIT, MAX_TURN_PER_FIT))
        pc = p.mean(0)
        new_theta = self.theta + FIT_GAIN * turn
        # the track's centroid lands halfway between where it is mapped now and where the fit puts it
        now, fitted = _rot(self.theta) @ pc + self.t, _rot(theta) @ pc + t
        self.theta = math.remainder(new_theta, math.tau)
        self.t = now + FIT_GAIN * (fitted - now) - _rot(self.theta) @ pc
        self.fits += 1
        self.version += 1
        if _bends(q):
            self.along_m = min(self.along_m, FIXED_ALONG_M)
        return True


def _bends(pts: np.ndarray) -> bool:
    """Do the directions along the polyline ``pts`` spread by more than `BEND_SPREAD` (a bend, which fixes the
    distance along the route)?"""
    tangents = np.diff(pts, axis=0)
    norms = np.hypot(*tangents.T)
    tangents = tangents[norms > 1e-6] / norms[norms > 1e-6, None]
    return len(tangents) > 2 and float(np.linalg.eigvalsh(tangents.T @ tangents / len(tangents))[0]) > BEND_SPREAD
