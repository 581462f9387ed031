"""The motion maths of the recovery macro-actions: straight drives in whole ticks, a plan re-timed to a speed cap,
an in-place turn undone closed-loop, and a backtrack's plan from the action buffer.

Pure functions and small state machines over (v, ω) commands and odometry poses: no tree, no robot. The tree's
nodes (`bt.recovery_actions`) are their clients, the way Nav2's tree nodes call its behaviour servers.
"""

from __future__ import annotations

import math

import numpy as np

from ..robot import CONTROL_DT

RUNNING, SUCCESS, FAILURE = "running", "success", "failure"  # what a motion's step returns


def straight_plan(distance: float, speed: float) -> tuple[int, float]:
    """Whole control ticks at up to ``speed`` that cover ``distance`` exactly: (ticks, the trimmed speed)."""
    ticks = int(math.ceil(distance / speed / CONTROL_DT - 1e-9)) if distance > 0 else 0
    return ticks, (distance / (ticks * CONTROL_DT) if ticks else speed)


def turn_rate(remaining: float, rate: float) -> float:
    """The yaw rate's size for ``remaining`` radians still to turn: up to ``rate``, tapering near the end so the turn
    does not overshoot (at least 0.25 rad/s, so it ends)."""
    return float(np.clip(3.0 * abs(remaining), 0.25, rate))


def retime(plan: list[tuple[float, float]], max_speed: float, dt: float = CONTROL_DT) -> list[tuple[float, float]]:
    """Re-time a plan of (v, ω) commands so no tick exceeds ``max_speed``, following the same path.

    The plan is a chain of arcs (length |v|·dt, turn ω·dt). Each new tick advances ``max_speed``·dt along the chain
    and turns by what the arcs it covers turn, so curvature is kept within each arc (a tick spanning two arcs blends
    them). Turns in place (v = 0) are kept as their own ticks.
    """
    out: list[tuple[float, float]] = []
    step = max_speed * dt
    sign, left, turn = 1.0, 0.0, 0.0  # distance and turn accumulated toward the current tick
    for v, w in plan:
        length, theta = abs(v) * dt, w * dt
        if length < 1e-9:
            if left > 0:
                out.append((sign * left / dt, turn / dt))
                left, turn = 0.0, 0.0
            out.append((0.0, w))
            continue
        if left > 0 and (v < 0) != (sign < 0):
            out.append((sign * left / dt, turn / dt))
            left, turn = 0.0, 0.0
        sign = -1.0 if v < 0 else 1.0
        k = theta / length  # curvature of this arc
        while length > 1e-12:
            take = min(step - left, length)
            left += take
            turn += k * take
            length -= take
            if left >= step - 1e-12:
                out.append((sign * left / dt, turn / dt))
                left, turn = 0.0, 0.0
    if left > 1e-12:
        out.append((sign * left / dt, turn / dt))
    return out



class TurnBack:
    """An in-place stretch of a backtrack's plan, undone closed-loop on the odometry yaw.

    Replaying an in-place turn's commands reversed inverts its profile: the taper that stopped the original turn
    becomes a ramp-up, and the robot, still turning at full rate when the commands end, overshoots by the
    deceleration's angle (about 17° at 1.5 rad/s and 4 rad/s²) before it reverses along the path — off the path it
    is meant to retrace. So the stretch is turned closed-loop, tapering near the end like a sidestep's turn
    (`sidestep.SidestepMotion`): back to
    the heading the robot had when the turn began, when the buffer recorded it, else by the commanded angle (which
    the acceleration limits make differ from the angle turned: 52° of commands for a 45° turn). Without a pose,
    its commands are replayed as they are.
    """

    def __init__(self, ticks: list[tuple[float, float]], target_yaw: float = float("nan")):
        self.ticks = list(ticks)
        self.angle = float(sum(w for _, w in ticks) * CONTROL_DT)
        self.rate = max(abs(w) for _, w in ticks)
        self.target_yaw = target_yaw
        self.max_ticks = 3 * len(ticks) + 10

    def start(self, pose) -> None:
        self.remaining, self.done = self.angle, 0
        self.prev_yaw = float(pose[2]) if pose is not None else None
        if pose is not None and math.isfinite(self.target_yaw):
            self.remaining = math.remainder(self.target_yaw - float(pose[2]), math.tau)

    def next(self, pose) -> float | None:
        """This tick's yaw rate, or None when turned."""
        if self.prev_yaw is None or pose is None:  # open loop
            if self.done >= len(self.ticks):
                return None
            self.done += 1
            return self.ticks[self.done - 1][1]
        self.remaining -= math.remainder(float(pose[2]) - self.prev_yaw, math.tau)
        self.prev_yaw = float(pose[2])
        if abs(self.remaining) <= math.radians(1.0) or self.done >= self.max_ticks:
            return None
        self.done += 1
        return math.copysign(turn_rate(self.remaining, self.rate), self.remaining)



def undo_plan(undo: list[tuple[float, float, float]], max_speed: float) -> list:
    """A backtrack's plan from the buffer's reversed steps (v, ω, heading when sent): each run of in-place ticks
    (v = 0) becomes one `TurnBack` back to the heading the turn began at (the run's last step, in reverse order), and
    the motion between is re-timed to ``max_speed`` (`retime`)."""
    out: list = []
    moving: list[tuple[float, float]] = []
    turn: list[tuple[float, float, float]] = []
    for v, w, yaw in undo + [(0.0, 0.0, float("nan"))]:  # a standstill sentinel flushes the last run
        if v == 0.0 and w != 0.0:
            if moving:
                out += retime(moving, max_speed)
                moving = []
            turn.append((v, w, yaw))
            continue
        if turn:
            out.append(TurnBack([(a, b) for a, b, _ in turn], target_yaw=turn[-1][2]))
            turn = []
        if v != 0.0:
            moving.append((v, w))
        elif moving:  # a standstill: nothing to undo, and the motions either side are timed apart
            out += retime(moving, max_speed)
            moving = []
    return out
