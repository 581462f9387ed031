"""A rotation or a sidestep, phase by phase: turn in place, advance, turn back, pass (along the heading or the route).

`SidestepMotion` is the behaviour server of the tree's `RotateLeft` / `RotateRight`: given the odometry pose each
tick, it decides the command and the outcome. What the guard allows and what driving does are its client's (the
tree node): ``client.hit(v)`` (what driving at ``v`` would run into, or None), ``client.blocked(v)`` (the same, and
the robot then holds and the memory says why), ``client.drive(v, ω)`` (command and cache), ``client.event(kind,
detail)``, and ``client.feedback_message``.
"""

from __future__ import annotations

import math

import numpy as np

from ..robot import CONTROL_DT
from .leg_path import LegPath
from .motion import FAILURE, RUNNING, SUCCESS, straight_plan


class SidestepMotion:
    """Rotate in place by ``angle_deg`` at up to ``rate`` rad/s, closed-loop on the odometry yaw, then optionally
    advance, turn back and pass (a sidestep).

    Args:
        sign: +1 turns left (counter-clockwise), -1 right.
        action: the macro-action's name (``rotate_left``), for messages.
        angle_deg, rate, advance_m, advance_speed, turn_back, pass_m: as the tree nodes take them
            (`bt.recovery_actions.RotateLeft`).

    Raises:
        ValueError: a value the motion cannot drive (a pass without the turn back).
    """

    LOOKAHEAD_M = 1.5  # the pursuit point of a pass along the route: this far along the path
    AIMED_DEG = 2.0  # a turn back along the route ends this near the pursuit point's bearing
    LANE_MAX_M = 0.6  # ... and its lane at most this far off the path: nearer a wall, boxes along it are in the way

    def __init__(self, sign: float, action: str, angle_deg: float, rate: float, advance_m: float,
                 advance_speed: float, turn_back: bool, pass_m: float):
        if angle_deg <= 0 or rate <= 0 or advance_m < 0 or advance_speed <= 0 or pass_m < 0:
            raise ValueError("angle_deg, rate and advance_speed must be positive, advance_m and pass_m at least 0")
        if pass_m > 0 and not turn_back:
            raise ValueError("pass_m needs turn_back: the pass runs along the original heading")
        self.sign, self.action = sign, action
        # whole ticks at up to advance_speed, the speed trimmed so each straight covers exactly its distance
        self.advance_ticks, self.advance_v = straight_plan(advance_m, advance_speed)
        self.pass_ticks, self.pass_v = straight_plan(pass_m, advance_speed)
        self.angle = math.radians(angle_deg)
        self.rate = rate
        self.turn_back = turn_back
        self.max_ticks = int(math.ceil(3 * self.angle / rate / CONTROL_DT)) + 10

    def start(self, pose, route: LegPath | None) -> None:
        """A new motion from ``pose`` (None: not yet known); ``route``: the leg's path for a pass along it."""
        self.turned, self.ticks, self.advanced, self.passed, self.phase = 0.0, 0, 0, 0, "turn"
        self.prev_yaw = float(pose[2]) if pose is not None else None
        self.route = route
        self.lane = 0.0  # a pass along the route keeps to this offset from the path (left positive)

    def step(self, pose, client) -> str:
        """One tick: RUNNING (a command was sent), SUCCESS or FAILURE."""
        if pose is not None and self.prev_yaw is not None:
            self.turned += abs(math.remainder(float(pose[2]) - self.prev_yaw, math.tau))
            self.prev_yaw = float(pose[2])
        remaining = self.angle - self.turned
        if remaining <= math.radians(2.0) and self.phase == "turn":
            self.phase = "advance"
        if self.phase == "advance":
            step = self._straight(client, "advanced", self.advance_ticks, "advancing", self.advance_v, cut_short=True)
            if step is not None:
                return step
            if not self.turn_back:
                client.feedback_message = f"turned {math.degrees(self.turned):.0f}°"
                return SUCCESS
            self.phase, self.turned, self.ticks = "back", 0.0, 0
            remaining = self.angle
            if self.route is not None and pose is not None:
                self.lane = float(np.clip(self.route.locate(pose)[1], -self.LANE_MAX_M, self.LANE_MAX_M))
        if self.route is not None and pose is not None and self.phase in ("back", "pass"):
            return self._along_route(pose, client)
        if self.phase == "back" and remaining <= math.radians(2.0):
            self.phase = "pass"
        if self.phase == "pass":
            step = self._straight(client, "passed", self.pass_ticks, "passing", self.pass_v)
            if step is not None:
                return step
            client.feedback_message = "side-stepped"
            return SUCCESS
        sign = self.sign if self.phase == "turn" else -self.sign
        return self._turn_tick(client, sign * float(np.clip(3.0 * remaining, 0.25, self.rate)),  # remaining > 2°
                               f"{'back' if self.phase == 'back' else self.action[7:]}: {math.degrees(self.turned):.0f}°",
                               f"could not turn: {math.degrees(self.turned):.0f}° of {math.degrees(self.angle):.0f}°")

    def _along_route(self, pose, client) -> str:
        """The turn back and the pass of a sidestep along the route: aim at the pursuit point (`LOOKAHEAD_M` along
        the path, at the lane's offset), then follow it (pure pursuit)."""
        aim = self.route.bearing_ahead(pose, self.LOOKAHEAD_M, self.lane)
        if self.phase == "back":
            if abs(aim) > math.radians(self.AIMED_DEG):
                return self._turn_tick(client, math.copysign(float(np.clip(3.0 * abs(aim), 0.25, self.rate)), aim),
                                       f"along the route: {math.degrees(aim):+.0f}° off",
                                       f"could not turn along the route: {math.degrees(aim):+.0f}° off")
            self.phase = "pass"
        if self.passed >= self.pass_ticks:
            client.feedback_message = "side-stepped along the route"
            return SUCCESS
        if client.blocked(self.pass_v):
            return FAILURE
        self.passed += 1
        omega = float(np.clip(2.0 * self.pass_v * math.sin(aim) / self.LOOKAHEAD_M, -self.rate, self.rate))
        client.drive(self.pass_v, omega)
        client.feedback_message = f"passing along the route {self.passed}/{self.pass_ticks}"
        return RUNNING

    def _turn_tick(self, client, omega: float, doing: str, could_not: str) -> str:
        """One tick of turning in place at ``omega``: RUNNING; FAILURE if the guard stops it or it took too long."""
        if client.blocked(0.0):
            return FAILURE
        if self.ticks >= self.max_ticks:
            client.feedback_message = could_not
            return FAILURE
        self.ticks += 1
        client.drive(0.0, omega)
        client.feedback_message = f"turning {doing}"
        return RUNNING

    def _straight(self, client, counter: str, total: int, label: str, v: float, cut_short: bool = False) -> str | None:
        """One tick of a straight drive at ``v`` counted in ``self.<counter>``: RUNNING; None once ``total`` ticks are
        done. Blocked by the guard: FAILURE (the motion stops), or with ``cut_short`` None (it just ends early)."""
        done = getattr(self, counter)
        if done >= total:
            return None
        if cut_short:
            hit = client.hit(v)
            if hit is not None:
                setattr(self, counter, total)
                client.event("guard", f"{self.action} {label} ended after {done}/{total} ticks: {hit.describe()}")
                return None
        elif client.blocked(v):
            return FAILURE
        setattr(self, counter, done + 1)
        client.drive(v, 0.0)
        client.feedback_message = f"{label} {done + 1}/{total}"
        return RUNNING
