"""Recovery macro-actions: rotate in place, backtrack along the cached path, creep, wait, re-check, ask for help.

Each macro-action is one multi-tick behaviour: RUNNING while it drives (one command per tick), SUCCESS when done.
They never decide whether the recovery worked — ``Recheck`` does, after the motion, from the detector. The nodes
hold status, ports, the guard and the memory; the motion maths are `recovery`'s (`recovery.sidestep` for a
rotation or sidestep, `recovery.motion` for a backtrack's plan), as Nav2's tree nodes call its behaviour servers.

The motions are guarded: with ``clearance_m`` above 0, every tick of a macro-action's own driving is checked
against what the robot perceives (`Services.ranges`: the robot's range sensor, or the free-space estimate from the
cameras) and stopped, as a failed attempt, when something in its way is nearer than that (`recovery.guard`).
Each macro-action also records itself in the `RecoveryMemory` (``recovery_memory``) when it starts, and the guard's
reason when it is stopped, for `TriedHere`.
"""


import math
from typing import Annotated, Literal

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from ..ood.bins import BIN_NAMES, beside_only
from ..ood.perception import Perception
from ..recovery.action_buffer import ActionBuffer
from ..recovery.guard import Blocked, blocking
from ..recovery.leg_path import LegPath
from ..recovery.memory import RecoveryMemory, Tried
from ..recovery.motion import FAILURE, RUNNING, SUCCESS, TurnBack, undo_plan
from ..recovery.sidestep import SidestepMotion
from ..robot import CONTROL_DT
from ..tree_parameters import tunable
from .base import ServiceBehaviour
from .services import Services

STATUS = {RUNNING: Status.RUNNING, SUCCESS: Status.SUCCESS, FAILURE: Status.FAILURE}  # a motion's step's outcome
MEMORY_PORT = PortInformation(RecoveryMemory, description="what was tried where (for TriedHere); this action is recorded",
                              required=False)


class _Guarded(ServiceBehaviour):
    """A macro-action that records itself in the recovery memory and checks its motion against the guard."""

    clearance_m = 0.0
    ACTION = ""

    def remember(self) -> None:
        memory: RecoveryMemory | None = self.read("recovery_memory")
        pose = self.read("pose")
        if pose is None and self.services.observation is not None:
            pose = self.services.observation.pose
        self.entry: Tried | None = (memory.record(self.ACTION, pose, self.services.now)
                                    if memory is not None and pose is not None else None)
        self.services.event("recovery_action", self.ACTION)

    def cache(self) -> None:
        """Put this tick's command in the action buffer, with the heading it was sent at, so a later backtrack
        retraces the real motion and undoes a turn to where it began."""
        buf = self.read("action_buffer")
        if buf is not None:
            pose = self.read("pose")
            buf.push(*self.robot.last_command, yaw=float(pose[2]) if pose is not None else None)

    def hit(self, v: float) -> Blocked | None:
        """What driving at ``v`` this tick would run into nearer than ``clearance_m`` (None: clear, or the guard off)."""
        return blocking(self.services.ranges(), v, self.clearance_m) if self.clearance_m > 0 else None

    def blocked(self, v: float) -> bool:
        """Would driving at ``v`` this tick run into something perceived nearer than ``clearance_m``? If so the robot
        holds, the event and the memory say why, and the caller returns FAILURE."""
        hit = self.hit(v)
        if hit is None:
            return False
        self.robot.hold()
        why = hit.describe()
        if self.entry is not None:
            self.entry.blocked, self.entry.blocked_side = why, hit.side
        self.services.event("blocked", f"{self.ACTION} {why}")
        self.feedback_message = why
        return True


class _Rotate(_Guarded):
    """Rotate in place by ``angle_deg`` at up to ``rate`` rad/s, closed-loop on the odometry yaw.

    The turn's commands go into the action buffer like the policy's, so the buffer always holds the path actually
    driven and a later backtrack first turns back, then reverses along it — through known safe states.

    With ``advance_m`` the turn is followed by a straight advance along the new heading, and with ``turn_back`` by a
    turn back to the original heading: a sidestep. The shipped policy corrects moderate heading errors but not large
    ones, and after a plain turn it steers straight back into what the robot turned away from; a detector that sees
    clutter a few metres ahead ends the sidestep before it, so ``pass_m`` carries the robot on past it along the
    original heading (a longer advance instead would reach a corridor's walls). docs/results.md has the figures.

    Args:
        angle_deg: how far to turn.
        rate: turn rate (rad/s); it tapers near the end so the turn does not overshoot.
        advance_m: straight advance after the turn (0: none).
        advance_speed: top speed of that advance and of the pass (m/s); trimmed so each covers its distance exactly
            in whole control ticks.
        turn_back: after the advance, turn back by the same angle.
        pass_m: after turning back, a straight advance along the original heading (0: none) — to carry the robot
            past what it side-stepped, since the policy steers back to the path centre as soon as it drives again.
        clearance_m: the guard (m from the robot's centre; 0: off). Something perceived nearer than this in the way
            of the pass stops the sidestep (FAILURE); in the way of the advance, it ends the advance early — the
            advance is there to move the robot aside, as far as it safely can — and the sidestep goes on.
        pass_along: ``heading`` (the pass runs along the original heading) or ``route``: the turn back aims along
            the leg's path at the offset the advance reached (at most `SidestepMotion.LANE_MAX_M`), and the pass follows the path
            there (pure pursuit) — round a bend, where the original heading points at its outer wall. Without a leg
            path, ``heading``.
    """

    SIGN = 0.0
    INPUT_PORTS = {
        "pose": PortInformation(np.ndarray, description="from Perceive"),
        "action_buffer": PortInformation(ActionBuffer, description="the turn is cached too, so a backtrack undoes it first",
                                         required=False),
        "recovery_memory": MEMORY_PORT,
        "leg_path": PortInformation(LegPath, description="the leg's path, for a pass along the route", required=False),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"pose": "/pose", "action_buffer": "/action_buffer", "recovery_memory": "/recovery_memory",
                    "leg_path": "/leg_path"}
    STATUSES = ("RUNNING while turning; SUCCESS when turned; FAILURE if the robot could not turn (in 3× the time) or "
                "the guard stopped it")

    def __init__(self, name: str, services: Services, angle_deg: Annotated[float, tunable("rotate_deg")],
                 rate: Annotated[float, tunable("rotate_rate")], advance_m: Annotated[float, tunable("advance_m")],
                 advance_speed: Annotated[float, tunable("advance_speed")],
                 turn_back: Annotated[bool, tunable("turn_back")], pass_m: Annotated[float, tunable("pass_m")],
                 clearance_m: Annotated[float, tunable("guard_clearance_m")] = 0.0,
                 pass_along: Literal["heading", "route"] = "heading", **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.clearance_m = clearance_m
        if pass_along not in ("heading", "route"):
            raise ValueError("pass_along must be heading or route")
        self.pass_along = pass_along
        self.motion = SidestepMotion(self.SIGN, self.ACTION, angle_deg, rate, advance_m, advance_speed, turn_back, pass_m)

    def initialise(self) -> None:
        self.motion.start(self.read("pose"), self.read("leg_path") if self.pass_along == "route" else None)
        self.remember()

    def update(self) -> Status:
        return STATUS[self.motion.step(self.read("pose"), self)]

    def drive(self, v: float, w: float) -> None:
        """Command, and cache: a later backtrack must undo this turn before reversing."""
        self.robot.command(v, w)
        self.cache()

    def event(self, kind: str, detail: str) -> None:
        self.services.event(kind, detail)


class RotateLeft(_Rotate):
    """Rotate left (counter-clockwise) in place by ``angle_deg`` at up to ``rate`` rad/s (closed-loop on yaw)."""

    SIGN = 1.0
    ACTION = "rotate_left"


class RotateRight(_Rotate):
    """Rotate right (clockwise) in place by ``angle_deg`` at up to ``rate`` rad/s (closed-loop on yaw)."""

    SIGN = -1.0
    ACTION = "rotate_right"


class Backtrack(_Guarded):
    """Retrace the recent path: replay the cached commands in reverse order with negated velocities.

    What is replayed is removed from the buffer, so a second backtrack goes further back, and the retraced length is
    taken off ``odometer_m`` (the position along the driven path), so re-driving it is not counted as progress. The undo plan is re-timed
    to ``max_speed`` (see `retime`): the same path, driven slower where the original was faster than the platform
    may reverse.

    Args:
        distance_m: path length to retrace.
        max_speed: reversing speed cap (m/s); the robot's own reversing limit (``limits.v_min``) caps it too.
        clearance_m: the guard: stop (FAILURE) when something behind is perceived nearer than this; 0: off. A robot
            that sees only ahead (the simulated one: forward cameras) cannot guard a reversal — the path retraced is
            the one just driven.
    """

    ACTION = "backtrack"
    INPUT_PORTS = {"action_buffer": PortInformation(ActionBuffer, description="commands of normal navigation"),
                   "pose": PortInformation(np.ndarray, description="from Perceive", required=False),
                   "recovery_memory": MEMORY_PORT}
    OUTPUT_PORTS = {"odometer_m": PortInformation(float, description="path position: reduced by what is retraced",
                                                  default_value=0.0)}
    DEFAULT_KEYS = {"action_buffer": "/action_buffer", "odometer_m": "/odometer_m", "pose": "/pose",
                    "recovery_memory": "/recovery_memory"}
    STATUSES = "RUNNING while reversing; SUCCESS when retraced; FAILURE when there is nothing to retrace or the guard stopped it"

    def __init__(self, name: str, services: Services, distance_m: Annotated[float, tunable("backtrack_m")],
                 max_speed: Annotated[float, tunable("backtrack_speed")],
                 clearance_m: Annotated[float, tunable("guard_clearance_m")] = 0.0, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if distance_m <= 0 or max_speed <= 0:
            raise ValueError("distance_m and max_speed must be positive")
        self.distance_m, self.max_speed, self.clearance_m = distance_m, max_speed, clearance_m

    def initialise(self) -> None:
        buf = self.read("action_buffer")
        undo = buf.take_reverse_with_yaw(max_distance_m=self.distance_m) if buf is not None else []
        # timed for what the platform may reverse at: a clamped tick would retrace less than it takes off the buffer
        limits = getattr(self.robot, "limits", None)
        speed = min(self.max_speed, -limits.v_min) if limits is not None and limits.v_min < 0 else self.max_speed
        self.plan = undo_plan(undo, speed)[::-1]  # pop() from the end
        self.total = len(self.plan)
        self.turning: TurnBack | None = None
        self.remember()

    def update(self) -> Status:
        if self.total == 0:
            self.feedback_message = "nothing to backtrack"
            return Status.FAILURE
        while True:
            if self.turning is None and self.plan and isinstance(self.plan[-1], TurnBack):
                self.turning = self.plan.pop()
                self.turning.start(self.read("pose"))
            if self.turning is None:
                break
            w = self.turning.next(self.read("pose"))
            if w is not None:
                self.robot.command(0.0, w)
                self.feedback_message = f"backtracking: turning back {math.degrees(self.turning.remaining):+.0f}°"
                return Status.RUNNING
            self.turning = None
        if not self.plan:
            self.feedback_message = f"retraced {self.total} steps"
            return Status.SUCCESS
        if self.blocked(self.plan[-1][0]):
            return Status.FAILURE
        self.robot.command(*self.plan.pop())
        self._set_output("odometer_m", self.last("odometer_m", 0.0) - abs(self.robot.last_command[0]) * CONTROL_DT)
        self.feedback_message = f"backtracking {self.total - len(self.plan)}/{self.total}"
        return Status.RUNNING


class Creep(_Guarded):
    """Let the policy steer, slowly and under the guard, for up to ``distance_m`` while the detector still flags OOD.

    After a turn toward the open side (the other side of a sidestep the guard stopped, say at a corridor's corner)
    the view is often still OOD for a second or so — a wall close beside, clutter in a side camera — though the way
    ahead is free, and standing still never clears it. Here the policy drives, its speed capped at ``max_speed``,
    while the guard checks every tick. It never drives blind: with no range scan at all, or a view that is OOD
    everywhere and still (``view_still``: the same scores as the tick before, as a blacked-out camera gives), it
    refuses (FAILURE) without moving. A view OOD everywhere that changes as the robot turns is a working camera
    close to things — a wall beside, clutter behind — and the guard judges the way ahead from it.

    Args:
        distance_m: the most it creeps.
        max_speed: forward speed cap (m/s).
        clearance_m: the guard's clearance (m). With 0 (the guard off) it refuses: this is the one macro-action that
            follows the policy while it is OOD.
        k_clear: consecutive in-distribution ticks that end the creep early (SUCCESS).
    """

    ACTION = "creep"
    INPUT_PORTS = {
        "perception": PortInformation(Perception, description="from Perceive (the policy's action this tick)"),
        "ok_streak": PortInformation(int, description="from Perceive", default_value=0),
        "view_still": PortInformation(bool, description="from Perceive: the scores as at the previous tick",
                                      default_value=False),
        "pose": PortInformation(np.ndarray, description="from Perceive", required=False),
        "action_buffer": PortInformation(ActionBuffer, description="the creep is cached, so a backtrack undoes it",
                                         required=False),
        "recovery_memory": MEMORY_PORT,
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"perception": "/perception", "ok_streak": "/ok_streak", "view_still": "/view_still", "pose": "/pose",
                    "action_buffer": "/action_buffer", "recovery_memory": "/recovery_memory"}
    STATUSES = ("RUNNING while creeping; SUCCESS at distance_m or once in distribution; FAILURE if the guard stops it, "
                "or with the guard off, without a range scan, or with the whole view OOD and still")

    def __init__(self, name: str, services: Services, distance_m: Annotated[float, tunable("creep_m")],
                 max_speed: Annotated[float, tunable("creep_speed")],
                 clearance_m: Annotated[float, tunable("guard_clearance_m")],
                 k_clear: Annotated[int, tunable("k_clear")], **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.distance_m, self.max_speed, self.clearance_m, self.k_clear = distance_m, max_speed, clearance_m, k_clear

    def initialise(self) -> None:
        self.crept = 0.0
        self.remember()

    def update(self) -> Status:
        p: Perception | None = self.read("perception")
        if self.clearance_m <= 0:
            self.feedback_message = "the guard is off: will not creep"
            return Status.FAILURE
        if p is None or (p.ood_everywhere and self.read("view_still", False)):
            self.feedback_message = "the whole view is OOD and still (a dead camera?): will not creep blind"
            return Status.FAILURE
        if self.services.ranges() is None:
            self.feedback_message = "no range scan: will not creep blind"
            return Status.FAILURE
        if self.crept >= self.distance_m - 1e-9 or self.read("ok_streak", 0) >= self.k_clear:
            self.feedback_message = f"crept {self.crept:.1f} m"
            return Status.SUCCESS
        v, w = p.action
        v = float(np.clip(v, 0.0, self.max_speed))
        if self.blocked(v):
            return Status.FAILURE
        self.robot.command(v, w)
        self.cache()
        self.crept += abs(self.robot.last_command[0]) * CONTROL_DT
        self.feedback_message = f"creeping {self.crept:.1f}/{self.distance_m:g} m"
        return Status.RUNNING


class Wait(_Guarded):
    """Stand still for up to ``max_s`` for trouble that may move off by itself — a pedestrian who stepped in close.

    Clear means ``k_clear`` consecutive ticks with the score under the band *and* back near the level it had before
    the detection (the onset channel's recent level when the wait began, times the onset bound): the onset channel's
    own ratio is no judge here, since its level catches up with a pedestrian who simply stays. Without an onset
    channel, clear means in distribution. Standing still drives nowhere, so a wait has nothing for the guard to check.

    SUCCESS once clear; FAILURE if still OOD after ``max_s`` — so in a selector the next option (a sidestep) follows
    in the same attempt. Turning away from a pedestrian close beside the robot would side-step towards the path edge
    (hedges, walls), while a pedestrian who stepped in usually walks off again.

    Args:
        max_s: longest wait.
        k_clear: consecutive clear ticks that end the wait.
    """

    ACTION = "wait"
    INPUT_PORTS = {"perception": PortInformation(Perception, description="from Perceive"),
                   "pose": PortInformation(np.ndarray, description="from Perceive", required=False),
                   "recovery_memory": MEMORY_PORT}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"perception": "/perception", "pose": "/pose", "recovery_memory": "/recovery_memory"}
    STATUSES = "RUNNING while waiting; SUCCESS once clear; FAILURE if still OOD after max_s"

    def __init__(self, name: str, services: Services, max_s: Annotated[float, tunable("wait_s")],
                 k_clear: Annotated[int, tunable("k_clear")], **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if max_s <= 0 or k_clear < 1:
            raise ValueError("max_s must be positive and k_clear at least 1")
        self.max_ticks, self.k_clear = max(1, int(round(max_s / CONTROL_DT))), k_clear

    def initialise(self) -> None:
        self.waited, self.clear = 0, 0
        p: Perception | None = self.read("perception")
        self.level = p.onset_level if p is not None else None
        self.remember()

    def _is_clear(self, p: Perception) -> bool:
        if self.level is None or p.onset_bound is None:
            return not p.ood
        level_input = p.onset_input if p.onset_input is not None else p.score
        return p.score <= p.bound and level_input <= self.level * p.onset_bound

    def update(self) -> Status:
        p: Perception | None = self.read("perception")
        self.clear = self.clear + 1 if p is not None and self._is_clear(p) else 0
        if self.clear >= self.k_clear:
            self.feedback_message = f"clear after {self.waited * CONTROL_DT:.1f} s"
            return Status.SUCCESS
        if self.waited >= self.max_ticks:
            self.feedback_message = f"still OOD after {self.waited * CONTROL_DT:.1f} s"
            return Status.FAILURE
        self.waited += 1
        self.robot.hold()
        self.feedback_message = f"waiting ({self.clear}/{self.k_clear} clear, {self.waited * CONTROL_DT:.1f} s)"
        return Status.RUNNING


class Recheck(ServiceBehaviour):
    """After a macro-action: hold still until the detector has been in distribution for ``k_clear`` ticks.

    With ``accept_beside`` it also succeeds when what is still OOD lies only beside the robot (one side bin, the
    middle clear) — after turning away from clutter, the clutter is in the side camera and stays OOD for as long as
    the robot stands next to it; the way ahead is what matters. ``ResumeNavigation``'s grace then keeps that
    beside-only trouble from re-triggering while the robot drives past it. A view with nothing localised (a
    blackout) never counts as beside, and nor does a goal the policy's distance head puts out of reach
    (`Perception.goal_unreachable`): the goal is where the robot is going, wherever the heatmap lies.

    Args:
        k_clear: consecutive in-distribution ticks that end the recovery.
        timeout_s: give up (this attempt failed) after this long.
        accept_beside: also succeed when the remaining OOD is beside the robot only.
    """

    INPUT_PORTS = {
        "ok_streak": PortInformation(int, description="from Perceive", default_value=0),
        "detection_bins": PortInformation(tuple, description="from Perceive", default_value=(False, False, False)),
        "perception": PortInformation(Perception, description="from Perceive (its goal check)", required=False),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"ok_streak": "/ok_streak", "detection_bins": "/detection_bins", "perception": "/perception"}
    STATUSES = "RUNNING while waiting; SUCCESS once clear (or beside only); FAILURE at the timeout (still OOD)"

    def __init__(self, name: str, services: Services, k_clear: Annotated[int, tunable("k_clear")],
                 timeout_s: Annotated[float, tunable("recheck_s")], accept_beside: bool = False, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if k_clear < 1:
            raise ValueError("k_clear must be at least 1")
        self.k_clear, self.timeout_ticks = k_clear, max(1, int(round(timeout_s / CONTROL_DT)))
        self.accept_beside = accept_beside

    def initialise(self) -> None:
        self.waited = 0

    def update(self) -> Status:
        streak = self.read("ok_streak", 0)
        if streak >= self.k_clear:
            self.feedback_message = f"clear for {streak} ticks"
            return Status.SUCCESS
        p: Perception | None = self.read("perception")
        beside = beside_only(self.read("detection_bins", (False,) * 3)) and not (p is not None and p.goal_unreachable)
        if self.accept_beside and self.waited >= self.k_clear and beside:
            self.feedback_message = "OOD only beside: the way ahead is clear"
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
    since detection. Asks once per recovery episode; afterwards holds the robot still."""

    INPUT_PORTS = {
        "perception": PortInformation(Perception, description="from Perceive", required=False),
        "detection_bins": PortInformation(tuple, description="from Perceive", default_value=(False, False, False)),
        "attempts": PortInformation(int, description="from RecoveryRetry", default_value=0),
        "episode_start_s": PortInformation(float, description="from RecoveryRetry", default_value=-1.0),
        "detected_at": PortInformation(float, description="from InDistribution", default_value=-1.0),
        "view_frozen": PortInformation(bool, description="from FrozenView", default_value=False),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"perception": "/perception", "detection_bins": "/detection_bins", "attempts": "/attempts",
                    "episode_start_s": "/episode_start_s", "detected_at": "/detected_at", "view_frozen": "/view_frozen"}
    STATUSES = "SUCCESS (help requested; the runner ends the mission)"

    def __init__(self, name: str, services: Services, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.asked_for: tuple | None = None

    def reason(self) -> str:
        p: Perception | None = self.read("perception")
        bins = self.read("detection_bins", (False, False, False))
        start = self.read("episode_start_s", -1.0)
        start = start if start >= 0 else self.read("detected_at", -1.0)
        actions = [e.detail or "" for e in self.services.events_since(start, "recovery_action")] if start >= 0 else []
        parts = [f"OOD persists after {len(actions)} recovery attempt{'s' * (len(actions) != 1)}"
                 + (f" ({', '.join(actions)})" if actions else "")]
        blocked = [e.detail or "" for e in self.services.events_since(start, "blocked")] if start >= 0 else []
        if blocked:
            parts.append("; ".join(blocked))
        if p is not None:
            parts.append(p.describe())
        hot = [n for n, b in zip(BIN_NAMES, bins) if b]
        if not hot and p is not None and p.goal_unreachable:
            parts.append("OOD bins: none")  # the goal check alone: nothing in the view itself
        elif not hot:
            parts.append("OOD bins: none (no single side; e.g. a blacked-out view)")
        else:  # both sides hot is as unlocalised as none (a black frame lights every bin of a distance map)
            both = "left" in hot and "right" in hot
            parts.append(f"OOD bins: {', '.join(hot)}" + (" (no single side; e.g. a blacked-out view)" if both else ""))
        if actions and self.read("view_frozen", False):
            parts.append("the whole view is OOD and unchanged after moving: the trouble moves with the robot (a camera?)")
        if start >= 0:
            parts.append(f"{self.services.now - start:.1f} s since detection")
        return "; ".join(parts)

    def update(self) -> Status:
        episode = (self.read("episode_start_s", -1.0), self.read("detected_at", -1.0))
        if self.asked_for != episode:  # once per recovery episode, however often it is ticked
            self.asked_for = episode
            reason = self.reason()
            self.robot.request_help(reason)
            self.services.event("get_help", reason)
            self.feedback_message = reason
        else:
            self.robot.hold()
        return Status.SUCCESS
