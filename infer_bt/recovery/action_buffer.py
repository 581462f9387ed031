"""`ActionBuffer`: the recent commands of normal navigation, replayed in reverse to backtrack along the path driven.

Backtracking through known safe states (the paper's first recovery primitive) means undoing the last commands: the
same commands in *reverse order* with *negated* velocities retrace a unicycle's path exactly when each is held for
one control period (acceleration limits make it approximate). Each command may carry the heading the robot had
when it was sent, so a backtrack can undo a turn to the heading it started from rather than by the commanded
angle, which acceleration limits make differ from the angle turned. What a backtrack used is removed, so a second
one goes further back rather than repeating the first.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class ActionBuffer:
    """A bounded history of (v, ω) commands sent while navigating normally.

    Args:
        capacity: the most commands kept (older ones fall off): 10 Hz × 30 s by default.
    """

    def __init__(self, capacity: int = 300):
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._buf: deque[tuple[float, float, float]] = deque(maxlen=capacity)

    def __len__(self) -> int:
        return len(self._buf)

    def push(self, v: float, omega: float, yaw: float | None = None) -> None:
        """Record one command, with the odometry heading (rad) the robot had when it was sent if known (non-finite
        commands are never recorded: they cannot be replayed safely)."""
        if np.isfinite(v) and np.isfinite(omega):
            self._buf.append((float(v), float(omega), float(yaw) if yaw is not None else float("nan")))

    def clear(self) -> None:
        self._buf.clear()

    def distance_m(self, dt: float = 0.1) -> float:
        """Path length the buffered commands cover."""
        return float(sum(abs(v) for v, _, _ in self._buf) * dt)

    def take_reverse(self, max_ticks: int | None = None, max_distance_m: float | None = None, dt: float = 0.1) -> list[tuple[float, float]]:
        """Remove the most recent commands (up to ``max_ticks`` or ``max_distance_m`` of travel) and return the plan
        that undoes them: newest first, velocities negated."""
        return [(v, w) for v, w, _ in self.take_reverse_with_yaw(max_ticks, max_distance_m, dt)]

    def take_reverse_with_yaw(self, max_ticks: int | None = None, max_distance_m: float | None = None,
                              dt: float = 0.1) -> list[tuple[float, float, float]]:
        """`take_reverse`, each step with the heading the robot had when the command it undoes was sent (nan:
        not recorded)."""
        plan: list[tuple[float, float, float]] = []
        travelled = 0.0
        while self._buf and (max_ticks is None or len(plan) < max_ticks):
            v, w, yaw = self._buf[-1]
            if max_distance_m is not None and plan and travelled + abs(v) * dt > max_distance_m + 1e-9:
                break
            self._buf.pop()
            plan.append((-v, -w, yaw))
            travelled += abs(v) * dt
        return plan
