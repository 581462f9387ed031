"""The guard on the tree's own motions: is anything perceived closer than a clearance along the way the robot drives?

A macro-action (a sidestep's advance and pass, a backtrack) drives open-loop, without the policy looking where it
goes. Each tick it asks `blocking` about the motion it is about to command, against the latest `RangeScan` (the
robot's own range sensor, or the policy's estimate from the cameras): what lies in the corridor the robot's body
sweeps — the bearings whose lateral offset at their range is within the robot's radius plus a margin — and how far
ahead along the motion it is. Something nearer than ``clearance_m`` blocks the motion.

The guard only reads what the robot perceives; the simulator's collision check stays the ground truth that the
evaluation counts, and nothing here reads it. Turning in place or standing still sweeps no corridor: a scan
reading inside the robot's own footprint plus the margin (a pressed bumper) blocks those too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..robot import CONTROL_DT, ROBOT_RADIUS_M, RangeScan

SIDE_MARGIN_M = 0.0  # how far beside the body the swept corridor reaches
TIE_M = 0.1  # readings this much farther than the nearest in the corridor are part of the same obstacle


@dataclass(frozen=True)
class Blocked:
    """Why a motion was stopped: what was seen, how far along the motion, and at which bearing."""

    distance_m: float
    bearing_rad: float
    direction: str  # "ahead", "behind" or "beside"
    source: str

    @property
    def side(self) -> str:
        """Where the obstacle sat: ``left`` or ``right`` of the motion, or ``ahead`` (within 5°; behind, reversing)."""
        if abs(self.bearing_rad) < np.radians(5) or self.direction == "behind":
            return "ahead"
        return "left" if self.bearing_rad > 0 else "right"

    def describe(self) -> str:
        side = "" if self.side == "ahead" else f", {abs(np.degrees(self.bearing_rad)):.0f}° {self.side}"
        return f"blocked: obstacle {self.distance_m:.1f} m {self.direction}{side} ({self.source})"


def nearest_in_path(scan: RangeScan, reverse: bool = False, radius_m: float = ROBOT_RADIUS_M,
                    margin_m: float = SIDE_MARGIN_M, clearance_m: float = 0.0) -> tuple[float, float]:
    """(distance along the motion, bearing) of the nearest reading in the corridor a straight drive forward (or in
    reverse) sweeps; (inf, 0) when the scan sees nothing there. The bearing (robot frame) is where the obstacle
    sits: the mean over the corridor's readings within ``TIE_M`` of the nearest, so a wall across the way reads
    straight ahead and a box's edge reads on its side.

    Nearer than ``clearance_m`` only the cone the corridor fills at the clearance counts: whatever a straight drive
    could reach was inside it while still that far away, so a reading nearer and wider is beside the robot — a wall
    it drives along, which a camera-based estimate reads too near when the wall fills its view."""
    heading = math.pi if reverse else 0.0
    r = np.maximum(np.asarray(scan.ranges, float), scan.min_range)
    seen = np.isfinite(r)
    r = np.where(seen, r, 0.0)
    rel = np.remainder(np.asarray(scan.bearings, float) - heading + math.pi, math.tau) - math.pi
    along = r * np.cos(rel)
    lateral = np.abs(r * np.sin(rel))
    width = radius_m + margin_m
    hit = seen & (along > 0) & (lateral <= width) & (lateral * max(clearance_m, 0.0) <= width * along)
    if not hit.any():
        return float("inf"), 0.0
    nearest = float(along[hit].min())
    tie = hit & (along <= nearest + TIE_M)
    return nearest, float(math.remainder(heading + float(rel[tie].mean()), math.tau))


def blocking(scan: RangeScan | None, v: float, clearance_m: float, radius_m: float = ROBOT_RADIUS_M,
             margin_m: float = SIDE_MARGIN_M) -> Blocked | None:
    """What blocks a motion at forward speed ``v`` (negative: reversing) for one control period, or None when it is
    clear (or there is no scan, or the guard is off: ``clearance_m`` 0). The scan is the one taken before the
    command, so the period's travel counts: the robot never ends a period nearer than the clearance."""
    if scan is None or clearance_m <= 0 or len(scan.ranges) == 0:
        return None
    if abs(v) < 1e-9:  # in place: only contact, or something inside the body's margin, stops it
        r = np.maximum(np.asarray(scan.ranges, float), scan.min_range)
        i = int(np.argmin(r))
        if r[i] <= radius_m + margin_m:
            return Blocked(float(r[i]), float(scan.bearings[i]), "beside", scan.source)
        return None
    distance, bearing = nearest_in_path(scan, reverse=v < 0, radius_m=radius_m, margin_m=margin_m, clearance_m=clearance_m)
    if distance - abs(v) * CONTROL_DT < clearance_m:
        return Blocked(distance, bearing, "behind" if v < 0 else "ahead", scan.source)
    return None
