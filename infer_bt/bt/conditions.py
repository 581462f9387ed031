"""Conditions: the CP-detection guard, the heatmap-bin checks, and leg completion."""


from typing import Annotated, Literal

import numpy as np
from py_trees.common import Status
from py_trees.ports import PortInformation

from ..ood.bins import BIN_NAMES, beside_only
from ..ood.perception import Perception
from ..recovery.guard import nearest_in_path
from ..recovery.leg_path import LegPath
from ..recovery.memory import RecoveryMemory
from ..robot import RangeScan
from ..tree_parameters import tunable
from .base import ServiceBehaviour
from .params import Bearing, Count, Fraction, PositiveMetres
from .services import Services


class InDistribution(ServiceBehaviour):
    """The CP-detection condition guarding the policy leaf, debounced and latched.

    Detection fires after ``n_consecutive`` OOD ticks — above the band, or a sudden onset above the onset channel's
    bound (one noisy frame does not start a recovery). It then
    *latches*: ``recovering`` stays true, and this condition keeps failing, until a recovery ends with
    ``ResumeNavigation`` — so a flicker back under the band cannot pre-empt a half-done macro-action, and the retry
    decorator above the recovery is not re-entered (which would reset its count). During a grace stretch opened by
    ``ResumeNavigation``, OOD that lies only beside the robot does not count (unless the goal check says the goal is
    out of reach: `Perception.goal_unreachable`).

    Args:
        n_consecutive: ticks above the band before detection.
    """

    INPUT_PORTS = {
        "ood_streak": PortInformation(int, description="from Perceive", default_value=0),
        "detection_bins": PortInformation(tuple, description="from Perceive", default_value=(False, False, False)),
        "perception": PortInformation(Perception, description="from Perceive (says which channel flagged)"),
        "odometer_m": PortInformation(float, description="from FollowPolicy", default_value=0.0),
        "grace_until_m": PortInformation(float, description="from ResumeNavigation", default_value=-1.0),
    }
    OUTPUT_PORTS = {
        "recovering": PortInformation(bool, description="latched detection; cleared by ResumeNavigation", default_value=False),
        "detected_at": PortInformation(float, description="time of the latest detection (s)", default_value=-1.0),
        "suspect": PortInformation(bool, description="a sudden onset seen, detection not yet confirmed (not in a grace "
                                   "pass)", default_value=False),
    }
    DEFAULT_KEYS = {"ood_streak": "/ood_streak", "detection_bins": "/detection_bins", "odometer_m": "/odometer_m",
                    "grace_until_m": "/grace_until_m", "recovering": "/recovering", "detected_at": "/detected_at",
                    "perception": "/perception", "suspect": "/suspect"}
    STATUSES = "SUCCESS while in distribution; FAILURE from detection until ResumeNavigation clears the latch"

    def __init__(self, name: str, services: Services, n_consecutive: Annotated[int, tunable("n_consecutive")],
                 **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if n_consecutive < 1:
            raise ValueError("n_consecutive must be at least 1")
        self.n = n_consecutive

    def update(self) -> Status:
        if self.last("recovering", False):
            self._set_output("suspect", False)
            self.feedback_message = "recovering"
            return Status.FAILURE
        streak = self.read("ood_streak", 0)
        in_grace = self.read("odometer_m", 0.0) < self.read("grace_until_m", -1.0)
        p = self.read("perception")
        goal_far = p is not None and p.goal_unreachable  # the goal out of reach is never beside the robot
        passing = in_grace and beside_only(self.read("detection_bins", (False,) * 3)) and not goal_far
        # only a sudden onset slows the robot: a score creeping over the band beside nominal clutter would, slowed,
        # stay there long enough to be confirmed
        self._set_output("suspect", 0 < streak < self.n and not passing and p is not None and p.onset_flag)
        if streak >= self.n and passing:
            self.feedback_message = "OOD beside only, passing it (grace)"
            return Status.SUCCESS
        if streak >= self.n:
            self._set_output("recovering", True)
            self._set_output("detected_at", float(self.services.now))
            why = "above the band" if p is None or not p.onset_flag or p.score > p.bound else "a sudden onset"
            self.services.event("ood_detected", f"{streak} ticks OOD ({why})")
            self.feedback_message = f"OOD: {streak} ticks OOD ({why})"
            return Status.FAILURE
        self.feedback_message = f"in distribution ({streak}/{self.n} above)"
        return Status.SUCCESS


class BinOOD(ServiceBehaviour):
    """Is one heatmap bin OOD (in the majority of the recent OOD ticks)?

    Args:
        bin: ``left``, ``middle`` or ``right``.
    """

    INPUT_PORTS = {"detection_bins": PortInformation(tuple, description="from Perceive", default_value=(False, False, False))}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"detection_bins": "/detection_bins"}
    STATUSES = "SUCCESS if the bin is OOD, else FAILURE"

    def __init__(self, name: str, services: Services, bin: Literal["left", "middle", "right"], **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if bin not in BIN_NAMES:
            raise ValueError(f"bin must be one of {', '.join(BIN_NAMES)}")
        self.bin = BIN_NAMES.index(bin)

    def update(self) -> Status:
        hot = bool(self.read("detection_bins", (False, False, False))[self.bin])
        self.feedback_message = f"{BIN_NAMES[self.bin]} bin {'OOD' if hot else 'in distribution'}"
        return Status.SUCCESS if hot else Status.FAILURE


class HeatmapLeans(ServiceBehaviour):
    """Does the heatmap's mass lean to one side (``heat_lean``, or ``heat_lean_middle``, beyond ``margin``)?

    Finer than the bins: it tells which side of the middle camera the trouble is on when the middle bin is OOD.
    ``region: middle`` looks inside the middle camera only: a box close in a side camera can light that side's bin
    beside clutter ahead, and then the whole map's lean and the bins would both name the wrong side.

    Args:
        side: ``left`` or ``right``.
        margin: how far from the centre the lean must be (the centroid runs −1 … +1).
        region: ``all`` (the three cameras) or ``middle`` (the middle camera alone).
    """

    INPUT_PORTS = {"heat_lean": PortInformation(float, description="from Perceive", default_value=0.0),
                   "heat_lean_middle": PortInformation(float, description="from Perceive", default_value=0.0)}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"heat_lean": "/heat_lean", "heat_lean_middle": "/heat_lean_middle"}
    STATUSES = "SUCCESS if the heatmap leans that way, else FAILURE"

    def __init__(self, name: str, services: Services, side: Literal["left", "right"],
                 margin: Annotated[float, tunable("lean_margin")], region: Literal["all", "middle"] = "all",
                 **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if side not in ("left", "right"):
            raise ValueError("side must be left or right")
        if region not in ("all", "middle"):
            raise ValueError("region must be all or middle")
        self.sign, self.margin = (-1.0 if side == "left" else 1.0), margin
        self.port = "heat_lean" if region == "all" else "heat_lean_middle"

    def update(self) -> Status:
        lean = float(self.read(self.port, 0.0))
        self.feedback_message = f"heatmap lean {lean:+.2f}"
        return Status.SUCCESS if self.sign * lean > self.margin else Status.FAILURE


class GoalUnreachable(ServiceBehaviour):
    """Does a goal-conditioned policy's goal check put its goal out of reach (`Perception.goal_unreachable`: the
    distance head beyond its calibrated bound, or the goal chain stalled)?

    Then the robot first looks about in place for a view from which the goal reads reachable (the tree's
    ``LookForTheGoal``). Always FAILURE for a path follower, whose perception has no goal check.
    """

    INPUT_PORTS = {"perception": PortInformation(Perception, description="from Perceive", required=False)}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"perception": "/perception"}
    STATUSES = "SUCCESS when the goal check fails (the goal out of reach), else FAILURE"

    def update(self) -> Status:
        p: Perception | None = self.read("perception")
        far = p is not None and p.goal_unreachable
        self.feedback_message = p.goal_reason() if far and p is not None else "goal within reach (or no goal check)"
        return Status.SUCCESS if far else Status.FAILURE


class SuddenOnset(ServiceBehaviour):
    """Did the trouble appear suddenly beside the robot — the onset or the change channel flagged most of the recent
    OOD ticks, and exactly one side bin is OOD with the middle clear?

    Static trouble comes into view gradually as the robot drives up to it; what jumps in within a tick beside it has
    moved there — a pedestrian stepping in close — and may move off again, so waiting is worth a try before steering
    round it. A blackout is sudden too but localises nothing, so it never counts. (In the scenario missions, clutter
    and barriers are placed in front of the robot at the failure time, which is sudden too — but in the middle.)
    """

    INPUT_PORTS = {
        "detection_onset": PortInformation(bool, description="from Perceive", default_value=False),
        "detection_bins": PortInformation(tuple, description="from Perceive", default_value=(False, False, False)),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"detection_onset": "/detection_onset", "detection_bins": "/detection_bins"}
    STATUSES = "SUCCESS for a sudden onset beside the robot, else FAILURE"

    def update(self) -> Status:
        beside = beside_only(self.read("detection_bins", (False, False, False)))
        onset = bool(self.read("detection_onset", False))
        self.feedback_message = f"onset {'yes' if onset else 'no'}, {'beside only' if beside else 'not beside only'}"
        return Status.SUCCESS if onset and beside else Status.FAILURE


class FrozenView(ServiceBehaviour):
    """Is the whole view still OOD and unchanged since this recovery began, though the robot has moved?

    Asked at the start of every attempt. At the first it only records the perception (and returns FAILURE); at a
    later one it succeeds when every bin is still OOD and neither the score nor any bin's score has changed by more
    than ``max_change`` (relative). Trouble in the scene changes as the robot backs off or turns — a barrier or a
    corner seen from 1 m further back scores differently — while a blacked-out camera gives the same frame, and the
    same scores, wherever the robot is: the trouble moved with it, and no further attempt will change it.

    Args:
        max_change: largest relative change of the score and of each bin's score that still counts as unchanged.
    """

    INPUT_PORTS = {
        "perception": PortInformation(Perception, description="from Perceive", required=False),
        "attempts": PortInformation(int, description="from RecoveryRetry", default_value=0),
    }
    OUTPUT_PORTS = {"view_frozen": PortInformation(bool, description="the verdict, for GetHelp's reason", default_value=False)}
    DEFAULT_KEYS = {"perception": "/perception", "attempts": "/attempts", "view_frozen": "/view_frozen"}
    STATUSES = "SUCCESS if the whole view is OOD and unchanged since the first attempt, else FAILURE"

    def __init__(self, name: str, services: Services, max_change: Fraction, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if max_change < 0:
            raise ValueError("max_change must be at least 0")
        self.max_change = max_change
        self.reference: np.ndarray | None = None

    def update(self) -> Status:
        p: Perception | None = self.read("perception")
        values = None if p is None else np.array([p.score, *p.bin_scores], float)
        if int(self.read("attempts", 0)) == 0 or self.reference is None or values is None or p is None:
            self.reference = values
            frozen, self.feedback_message = False, "first attempt: view recorded"
        else:
            change = float(np.max(np.abs(values - self.reference) / np.maximum(np.abs(self.reference), 1e-9)))
            frozen = bool(p.ood_everywhere and change <= self.max_change)
            self.feedback_message = f"whole view OOD: {p.ood_everywhere}; changed by {change:.1%}"
        self._set_output("view_frozen", frozen)
        return Status.SUCCESS if frozen else Status.FAILURE


class AttemptsBelow(ServiceBehaviour):
    """Have fewer than ``n`` recovery attempts failed in this episode (``attempts`` from ``RecoveryRetry``)?

    Guards macro-actions that should not be repeated: a sidestep that did not help is undone by the backtrack that
    follows (the buffer holds it), where a second sidestep the same way would compound the offset.

    Args:
        n: attempts allowed before this branch is closed.
    """

    INPUT_PORTS = {"attempts": PortInformation(int, description="from RecoveryRetry", default_value=0)}
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"attempts": "/attempts"}
    STATUSES = "SUCCESS if fewer than n attempts failed, else FAILURE"

    def __init__(self, name: str, services: Services, n: Count, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.n = n

    def update(self) -> Status:
        attempts = int(self.read("attempts", 0))
        self.feedback_message = f"{attempts} attempts failed (limit {self.n})"
        return Status.SUCCESS if attempts < self.n else Status.FAILURE


class TriedHere(ServiceBehaviour):
    """Was ``action`` already tried (at least ``at_least`` times) within ``radius_m`` of where the robot is, in this
    recovery episode?

    The robot is recovering here again, so what was tried here did not get it past: the tree uses this to avoid a
    failed sidestep direction, to try the other side, and to backtrack further on a second visit. It reads the
    `RecoveryMemory` the macro-actions record themselves in; the episode starts where ``RecoveryRetry`` says.

    Args:
        action: ``rotate_left``, ``rotate_right``, ``backtrack``, ``wait`` or ``creep``.
        radius_m: how near counts as here; 0 switches the memory off (never tried).
        at_least: how many tries count.
        revisit: count only tries whose recovery ended (navigation resumed), so the robot drove on and came back:
            a second visit, not a second attempt of the same recovery.
        blocked_on: count only tries the guard stopped with the obstacle on this side of the motion (``left``,
            ``right`` or ``ahead``; empty: every try) — a sidestep's pass stopped by what it stepped away from
            was too short, one stopped on the side it stepped to met a wall.
    """

    INPUT_PORTS = {
        "recovery_memory": PortInformation(RecoveryMemory, description="written by the macro-actions", required=False),
        "pose": PortInformation(np.ndarray, description="from Perceive"),
        "episode_start_s": PortInformation(float, description="from RecoveryRetry", default_value=-1.0),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"recovery_memory": "/recovery_memory", "pose": "/pose", "episode_start_s": "/episode_start_s"}
    STATUSES = "SUCCESS if tried here in this episode (that often), else FAILURE"

    def __init__(self, name: str, services: Services,
                 action: Literal["rotate_left", "rotate_right", "backtrack", "wait", "creep"],
                 radius_m: Annotated[float, tunable("memory_radius_m")], at_least: Count = 1, revisit: bool = False,
                 blocked_on: Literal["", "left", "right", "ahead"] = "", **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.action, self.radius_m, self.at_least, self.revisit = action, radius_m, at_least, revisit
        self.blocked_on = blocked_on or None

    def update(self) -> Status:
        memory: RecoveryMemory | None = self.read("recovery_memory")
        pose = self.read("pose")
        if memory is None or pose is None or self.radius_m <= 0:
            self.feedback_message = "memory off" if self.radius_m <= 0 else "no memory"
            return Status.FAILURE
        tried = memory.near(self.action, pose, self.radius_m, since_s=self.read("episode_start_s", -1.0),
                            revisit=self.revisit, blocked_on=self.blocked_on)
        blocked = sum(e.blocked is not None for e in tried)
        self.feedback_message = (f"{self.action} tried {len(tried)}× within {self.radius_m:g} m"
                                 + (" (then resumed)" if self.revisit else "")
                                 + (f" (blocked on the {self.blocked_on})" if self.blocked_on else "")
                                 + (f" ({blocked} blocked)" if blocked else ""))
        return Status.SUCCESS if len(tried) >= self.at_least else Status.FAILURE


class PathClear(ServiceBehaviour):
    """Is the way clear for ``distance_m`` along a heading ``angle_deg`` to one ``side`` of the robot's own, as far
    as the robot perceives (`Services.ranges`: its range sensor, or the estimate from the cameras)?

    The free-space side of a choice the heatmap alone cannot make: which way to turn when the trouble lies ahead.
    With no scan it answers FAILURE (not known to be clear).

    Args:
        side: ``left`` or ``right``.
        angle_deg: how far off the heading to that side (0: straight ahead).
        distance_m: how far it must be clear.
    """

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}
    STATUSES = "SUCCESS if nothing is perceived in the way for distance_m, else FAILURE (or no scan)"

    def __init__(self, name: str, services: Services, side: Literal["left", "right"], angle_deg: Bearing,
                 distance_m: Annotated[float, tunable("turn_clear_m")], **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if side not in ("left", "right"):
            raise ValueError("side must be left or right")
        self.heading, self.distance_m = np.radians(angle_deg) * (1.0 if side == "left" else -1.0), distance_m

    def update(self) -> Status:
        scan = self.services.ranges()
        if scan is None:
            self.feedback_message = "no range scan"
            return Status.FAILURE
        turned = RangeScan(np.asarray(scan.bearings) - self.heading, scan.ranges, scan.min_range, scan.source)
        along, _ = nearest_in_path(turned, clearance_m=self.distance_m)
        self.feedback_message = (f"clear for {self.distance_m:g} m at {np.degrees(self.heading):+.0f}°" if along >= self.distance_m
                                 else f"something {along:.1f} m away at {np.degrees(self.heading):+.0f}°")
        return Status.SUCCESS if along >= self.distance_m else Status.FAILURE


class RouteTurns(ServiceBehaviour):
    """Does the leg's path turn to ``side`` within ``ahead_m`` of where the robot is?

    The heatmap says where the trouble is, not where the way goes (`infer_bt.recovery.leg_path`). This node looks
    along the leg's path from the point nearest the robot, ``ahead_m`` further on, and answers SUCCESS when that
    point lies at least ``min_deg`` to ``side`` of the robot's heading.

    Args:
        side: ``left`` or ``right``.
        ahead_m: how far along the path to look; 0 switches it off (never turns).
        min_deg: how far off the heading the point must lie.
    """

    INPUT_PORTS = {
        "pose": PortInformation(np.ndarray, description="from Perceive"),
        "leg_path": PortInformation(LegPath, description="the leg's path, written by the runner", required=False),
    }
    OUTPUT_PORTS: dict = {}
    DEFAULT_KEYS = {"pose": "/pose", "leg_path": "/leg_path"}
    STATUSES = "SUCCESS if the path ahead lies that way, else FAILURE (or no path)"

    def __init__(self, name: str, services: Services, side: Literal["left", "right"],
                 ahead_m: Annotated[float, tunable("route_ahead_m")],
                 min_deg: Annotated[float, tunable("route_min_deg")], **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        if side not in ("left", "right"):
            raise ValueError("side must be left or right")
        self.sign, self.ahead_m, self.min_deg = (1.0 if side == "left" else -1.0), ahead_m, min_deg

    def update(self) -> Status:
        pose, path = self.read("pose"), self.read("leg_path")
        if self.ahead_m <= 0 or pose is None or path is None:
            self.feedback_message = "route off" if self.ahead_m <= 0 else "no leg path"
            return Status.FAILURE
        bearing = np.degrees(path.bearing_ahead(pose, self.ahead_m))
        self.feedback_message = f"the path {self.ahead_m:g} m on lies {bearing:+.0f}° off the heading"
        return Status.SUCCESS if self.sign * bearing >= self.min_deg else Status.FAILURE


class LegReached(ServiceBehaviour):
    """Has the robot reached the current leg's goal pose?

    Reached means within ``radius_m`` of the goal, or past the goal line (the line through the goal square to its
    heading) by at most ``width_m`` and within ``width_m`` to either side — a robot that swerved round an obstacle still finishes the leg.
    The runner writes the goal (x, y, yaw) at the start of each leg. Where the robot knows its progress only within a
    tolerance (drifting odometry, ``goal_tolerance_m`` from the runner), the goal line counts that much before it.

    Args:
        radius_m: distance to the goal that counts as reached.
        width_m: how far to either side the goal line extends.
    """

    INPUT_PORTS = {
        "pose": PortInformation(np.ndarray, description="from Perceive"),
        "goal": PortInformation(np.ndarray, description="(x, y, yaw) of the leg's end, written by the runner"),
        "goal_tolerance_m": PortInformation(float, description="how far before the goal line the leg may end: the "
                                            "progress's uncertainty, written by the runner (0 when exact)",
                                            required=False, default_value=0.0),
    }
    OUTPUT_PORTS = {"leg_reached": PortInformation(bool, description="read by the runner", default_value=False)}
    DEFAULT_KEYS = {"pose": "/pose", "goal": "/goal", "leg_reached": "/leg_reached",
                    "goal_tolerance_m": "/goal_tolerance_m"}
    STATUSES = "SUCCESS once reached (and leg_reached set), else FAILURE"

    def __init__(self, name: str, services: Services, radius_m: Annotated[float, tunable("goal_radius_m")],
                 width_m: PositiveMetres = 4.0, **kwargs):
        super().__init__(name=name, services=services, **kwargs)
        self.radius_m, self.width_m = radius_m, width_m

    def update(self) -> Status:
        pose, goal = self.read("pose"), self.read("goal")
        if pose is None or goal is None:
            self.feedback_message = "no goal"
            return Status.FAILURE
        d = pose[:2] - goal[:2]
        along = d[0] * np.cos(goal[2]) + d[1] * np.sin(goal[2])
        across = -d[0] * np.sin(goal[2]) + d[1] * np.cos(goal[2])
        early = float(self.read("goal_tolerance_m", 0.0) or 0.0)
        reached = float(np.hypot(*d)) <= self.radius_m or (-early <= along <= self.width_m and abs(across) <= self.width_m)
        self._set_output("leg_reached", bool(reached))
        self.feedback_message = f"{np.hypot(*d):.1f} m to the goal"
        return Status.SUCCESS if reached else Status.FAILURE
