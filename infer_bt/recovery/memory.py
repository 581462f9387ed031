"""`RecoveryMemory`: which macro-actions the tree has tried, where, and what stopped them.

A macro-action records itself when it starts (its name and the pose it started from) and, when the guard stops
it, why. The tree's `TriedHere` condition asks it whether an action was already tried within a few metres of the
robot in this recovery episode: the robot is recovering there again, so what was tried did not get it past. That
is how the informed tree avoids repeating a failed sidestep direction, tries the other side, and backtracks further
on a second visit — with the strategy in the tree file, not inside a node. ``ResumeNavigation`` marks the entries
of a recovery that ended: a try marked so, with the robot recovering near it again, is a revisit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Tried:
    """One macro-action the tree started."""

    action: str
    xy: tuple[float, float]
    t_s: float
    blocked: str | None = None  # the guard's reason, when it stopped the action
    blocked_side: str | None = None  # where what stopped it sat: "left", "right" or "ahead" (`Blocked.side`)
    recovered: bool = False  # the recovery it was part of ended (navigation resumed) — and yet the robot is back


class RecoveryMemory:
    """Every macro-action started in the run, in order (a run's recoveries are a few dozen at most)."""

    def __init__(self) -> None:
        self.tried: list[Tried] = []

    def __len__(self) -> int:
        return len(self.tried)

    def record(self, action: str, pose, t_s: float) -> Tried:
        entry = Tried(action, (float(pose[0]), float(pose[1])), float(t_s))
        self.tried.append(entry)
        return entry

    def resumed(self) -> None:
        """Navigation resumed: every entry so far belongs to a recovery that ended (see `near`'s ``revisit``)."""
        for e in self.tried:
            e.recovered = True

    def near(self, action: str, pose, radius_m: float, since_s: float = -np.inf, revisit: bool = False,
             blocked_on: str | None = None) -> list[Tried]:
        """Entries of ``action`` started within ``radius_m`` of ``pose`` at or after ``since_s`` (none for a radius
        of 0: memory off); with ``revisit``, only those whose recovery ended — the robot drove on and is back; with
        ``blocked_on``, only those the guard stopped with the obstacle on that side."""
        if radius_m <= 0:
            return []
        x, y = float(pose[0]), float(pose[1])
        return [e for e in self.tried if e.action == action and e.t_s >= since_s - 1e-9 and (e.recovered or not revisit)
                and (blocked_on is None or e.blocked_side == blocked_on)
                and np.hypot(e.xy[0] - x, e.xy[1] - y) <= radius_m]
