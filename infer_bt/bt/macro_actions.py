"""Recovery macro-actions: rotate in place, backtrack along the cached path, re-check, and ask for help.

Each macro-action is one multi-tick behaviour: RUNNING while it drives (one command per tick), SUCCESS when done.
They never decide whether the recovery worked — ``Recheck`` does, after the motion, from the detector.
"""


import math

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from ..ood.bins import BIN_NAMES
from ..ood.policy import Perception
from ..recovery.action_buffer import ActionBuffer
from ..robot import CONTROL_DT
from .base import ServiceBehaviour
from .services import Services


class _Rotate(ServiceBehaviour):
    """Rotate in place by ``angle_deg`` at up to ``rate`` rad/s, closed-loop on the odometry yaw.

    Args:
        angle_deg: how far to turn.
        rate: turn rate (rad/s); it tapers near the end so the turn does not overshoot.
    """

    SIGN = 0.0
    ACTION = ""
    INPUT_PORTS = {"pose": PortInformation(np.ndarray, description="from Perceive")}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"pose": "/pose"}
    STATUSES = "RUNNING while turning; SUCCESS when turned; FAILURE if the robot could not turn (in 3× the time)"

    def __init__(self, name: str, services: Services, angle_deg: float = 45.0, rate: float = 0.8, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if angle_deg <= 0 or rate <= 0:
            raise ValueError("angle_deg and rate must be positive")
        self.angle = math.radians(angle_deg)
        self.rate = rate
        self.max_ticks = int(math.ceil(3 * self.angle / rate / CONTROL_DT)) + 10

    def initialise(self) -> None:
        self.turned, self.ticks = 0.0, 0
        pose = self.read("pose")
        self.prev_yaw = float(pose[2]) if pose is not None else None
        self.services.event("recovery_action", self.ACTION)

    def update(self) -> Status:
        pose = self.read("pose")
        if pose is not None and self.prev_yaw is not None:
            self.turned += abs(math.remainder(float(pose[2]) - self.prev_yaw, math.tau))
            self.prev_yaw = float(pose[2])
        remaining = self.angle - self.turned
        if remaining <= math.radians(2.0):
            self.feedback_message = f"turned {math.degrees(self.turned):.0f}°"
            return Status.SUCCESS
        if self.ticks >= self.max_ticks:
            self.feedback_message = f"could not turn: {math.degrees(self.turned):.0f}° of {math.degrees(self.angle):.0f}°"
            return Status.FAILURE
        self.ticks += 1
        self.robot.command(0.0, self.SIGN * float(np.clip(3.0 * remaining, 0.25, self.rate)))
        self.feedback_message = f"turning {self.ACTION[7:]}: {math.degrees(self.turned):.0f}°"
        return Status.RUNNING


class RotateLeft(_Rotate):
    """Rotate left (counter-clockwise) in place by ``angle_deg`` at up to ``rate`` rad/s (closed-loop on yaw)."""

    SIGN = 1.0
    ACTION = "rotate_left"


class RotateRight(_Rotate):
    """Rotate right (clockwise) in place by ``angle_deg`` at up to ``rate`` rad/s (closed-loop on yaw)."""

    SIGN = -1.0
    ACTION = "rotate_right"


class Backtrack(ServiceBehaviour):
    """Retrace the recent path: replay the cached commands in reverse order with negated velocities.

    What is replayed is removed from the buffer, so a second backtrack goes further back. A command whose reverse
    would exceed ``max_speed`` is split over several ticks at a proportionally lower speed and yaw rate, which
    traces the same arc — the retrace stays exact within the platform's reversing limit.

    Args:
        distance_m: path length to retrace.
        max_speed: reversing speed cap (m/s).
    """

    INPUT_PORTS = {"action_buffer": PortInformation(ActionBuffer, description="commands of normal navigation")}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"action_buffer": "/action_buffer"}
    STATUSES = "RUNNING while reversing; SUCCESS when retraced; FAILURE when there is nothing to retrace"

    def __init__(self, name: str, services: Services, distance_m: float = 1.5, max_speed: float = 0.4, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if distance_m <= 0 or max_speed <= 0:
            raise ValueError("distance_m and max_speed must be positive")
        self.distance_m, self.max_speed = distance_m, max_speed

    def initialise(self) -> None:
        buf = self.read("action_buffer")
        undo = buf.take_reverse(max_distance_m=self.distance_m) if buf is not None else []
        self.plan: list[tuple[float, float]] = []
        for v, w in undo:
            n = max(1, math.ceil(abs(v) / self.max_speed - 1e-9))
            self.plan += [(v / n, w / n)] * n
        self.plan.reverse()  # pop() from the end
        self.total = len(self.plan)
        self.services.event("recovery_action", "backtrack")

    def update(self) -> Status:
        if self.total == 0:
            self.feedback_message = "nothing to backtrack"
            return Status.FAILURE
        if not self.plan:
            self.feedback_message = f"retraced {self.total} ticks"
            return Status.SUCCESS
        self.robot.command(*self.plan.pop())
        self.feedback_message = f"backtracking {self.total - len(self.plan)}/{self.total}"
        return Status.RUNNING


class Recheck(ServiceBehaviour):
    """After a macro-action: hold still until the detector has been in distribution for ``k_clear`` ticks.

    Args:
        k_clear: consecutive in-distribution ticks that end the recovery.
        timeout_s: give up (this attempt failed) after this long.
    """

    INPUT_PORTS = {"ok_streak": PortInformation(int, description="from Perceive", default_value=0)}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"ok_streak": "/ok_streak"}
    STATUSES = "RUNNING while waiting; SUCCESS once clear; FAILURE at the timeout (still OOD)"

    def __init__(self, name: str, services: Services, k_clear: int = 3, timeout_s: float = 1.0, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if k_clear < 1:
            raise ValueError("k_clear must be at least 1")
        self.k_clear, self.timeout_ticks = k_clear, max(1, int(round(timeout_s / CONTROL_DT)))

    def initialise(self) -> None:
        self.waited = 0

    def update(self) -> Status:
        streak = self.read("ok_streak", 0)
        if streak >= self.k_clear:
            self.feedback_message = f"clear for {streak} ticks"
            return Status.SUCCESS
        if self.waited >= self.timeout_ticks:
            self.feedback_message = "still OOD"
            return Status.FAILURE
        self.waited += 1
        self.robot.hold()
        self.feedback_message = f"re-checking ({streak}/{self.k_clear} clear)"
        return Status.RUNNING


class GetHelp(ServiceBehaviour):
    """Stop and ask for assistance, saying why: attempts made, the score against the band, the OOD bins, and the time
    since detection. Asks once; afterwards holds the robot still."""

    INPUT_PORTS = {
        "perception": PortInformation(Perception, description="from Perceive", required=False),
        "detection_bins": PortInformation(tuple, description="from Perceive", default_value=(False, False, False)),
        "attempts": PortInformation(int, description="from RecoveryRetry", default_value=0),
        "episode_start_s": PortInformation(float, description="from RecoveryRetry", default_value=-1.0),
        "detected_at": PortInformation(float, description="from InDistribution", default_value=-1.0),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"perception": "/perception", "detection_bins": "/detection_bins", "attempts": "/attempts",
                    "episode_start_s": "/episode_start_s", "detected_at": "/detected_at"}
    STATUSES = "SUCCESS (help requested; the runner ends the mission)"

    def initialise(self) -> None:
        self.asked = False

    def reason(self) -> str:
        p: Perception | None = self.read("perception")
        bins = self.read("detection_bins", (False, False, False))
        start = self.read("episode_start_s", -1.0)
        start = start if start >= 0 else self.read("detected_at", -1.0)
        actions = [e.detail for e in self.services.events_since(start, "recovery_action")] if start >= 0 else []
        parts = [f"OOD persists after {len(actions)} recovery attempt{'s' * (len(actions) != 1)}"
                 + (f" ({', '.join(actions)})" if actions else "")]
        if p is not None:
            parts.append(f"score {p.score:.1f} {'>' if p.ood else '<='} bound {p.bound:.1f}")
        hot = [n for n, b in zip(BIN_NAMES, bins) if b]
        parts.append(f"OOD bins: {', '.join(hot)}" if hot else "OOD bins: none (no single side; e.g. a blacked-out view)")
        if start >= 0:
            parts.append(f"{self.services.now - start:.1f} s since detection")
        return "; ".join(parts)

    def update(self) -> Status:
        if not self.asked:
            self.asked = True
            reason = self.reason()
            self.robot.request_help(reason)
            self.services.event("get_help", reason)
            self.feedback_message = reason
        else:
            self.robot.hold()
        return Status.SUCCESS
