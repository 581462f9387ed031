"""Test doubles for exercising recovery logic without a simulator or a trained model.

* `parse_script` turns a compact detection script — ``"ok*20, ood:R*3, ok*5"`` — into per-tick detections.
* `ScriptedPolicy` has the `OODAwarePolicy` interface (``step``, ``reset``) and returns those detections as
  `Perception` objects (with a matching heatmap, bin scores and side).
* `RecordingRobot` implements `Robot`, integrates the commands it is sent, and records every command, stop and help
  request for assertions; `WalledRobot` adds walls it measures its free space against (`RangeSensor`), for the
  guard.
* `TreeHarness` loads any tree (a name in ``trees/`` or a YAML/XML path) with those two injected, ticks it, and
  reports per tick the root status, the active leaf and each node's status, plus the macro-actions taken, the commands
  sent and the help reason. The pytest plugin (installed with the package) exposes it as the ``tree_harness`` fixture::

      def test_right_side_trouble_turns_left(tree_harness):
          h = tree_harness("infer", "ok*10, ood:R*3, ok*10")
          h.run(40)
          assert h.macro_actions == ["rotate_left"]
          assert h.help_reason is None

Script items (comma separated, each optionally ``*N``): ``ok`` (in distribution); ``ood`` (detected, nothing localised:
a flat map, as for a blackout); ``ood:L``, ``ood:M``, ``ood:R`` or combinations such as ``ood:LR`` (detected, those bins
OOD: the score above the band); ``jump``, ``jump:R`` … (detected by the onset channel alone: a sudden jump, the score
still under the band); ``goal`` (a goal-conditioned policy's goal check failing: its distance head puts the goal beyond
the bound, the score under the band, no bin OOD; as a deployed policy reports it by default, that tick is not OOD,
so it starts no recovery but holds one: ``ood*4, goal*100``); ``infeasible`` (both: the score above the band and the
goal check failing, no bin OOD, as an infeasible goal looks; ``infeasible:M`` … with those bins OOD, as clutter
that hides the goal looks). After the script ends the policy keeps answering ``ok``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .ood.bins import side_of
from .ood.perception import Perception
from .robot import CONTROL_DT, Observation, RangeScan
from .sim.kinematics import Limits, integrate

if TYPE_CHECKING:
    import py_trees

_ITEM = re.compile(r"^(ok|ood|jump|goal|infeasible)(?::([LMR]{1,3}))?(?:\*(\d+))?$")


@dataclass(frozen=True)
class ScriptedTick:
    ood: bool
    bins: tuple[bool, bool, bool] = (False, False, False)
    onset: bool = False  # detected by the onset channel (the score under the band)
    goal_far: bool = False  # the goal check fails (the goal beyond the distance head's bound)


def parse_script(script: str) -> list[ScriptedTick]:
    """Parse a detection script; raises ValueError naming the bad item and its position."""
    ticks: list[ScriptedTick] = []
    for i, raw in enumerate(script.split(","), start=1):
        item = raw.strip()
        m = _ITEM.match(item)
        if not m:
            raise ValueError(f"script item {i} {item!r}: expected ok, ood, ood:[LMR], jump, jump:[LMR], goal, "
                             "infeasible or infeasible:[LMR], optionally *N")
        kind, sides, count = m.group(1), m.group(2) or "", int(m.group(3) or 1)
        if kind in ("ok", "goal") and sides:
            raise ValueError(f"script item {i} {item!r}: only ood, jump and infeasible take bins")
        if len(set(sides)) != len(sides):
            raise ValueError(f"script item {i} {item!r}: a bin is repeated")
        bins = ("L" in sides, "M" in sides, "R" in sides)
        ticks += [ScriptedTick(kind in ("ood", "jump", "infeasible"), bins, kind == "jump",
                               kind in ("goal", "infeasible"))] * count
    return ticks


class ScriptedPolicy:
    """Plays a detection script tick by tick through the `OODAwarePolicy` interface.

    Args:
        script: a detection script (see the module docstring) or parsed ticks.
        action: the (v, ω) the 'policy' proposes on every tick.
        bound: the band bound reported; scores are 2× it when OOD and 0.5× otherwise.
        image_hw: per-camera image size of the synthetic heatmap.
        live_view: the scores move a little with the robot's pose, as a working camera's do (by default they are
            the same on every tick of a kind, as a dead camera's are: `Perceive`'s ``view_still``).
    """

    def __init__(self, script: str | list[ScriptedTick], action: tuple[float, float] = (0.5, 0.0), bound: float = 10.0,
                 image_hw: tuple[int, int] = (48, 64), live_view: bool = False):
        self.live_view = live_view
        self.ticks = parse_script(script) if isinstance(script, str) else list(script)
        self.action = action
        self.bound = bound
        self.image_hw = image_hw
        self.i = 0
        self.t = 0
        self.resets = 0
        # a script with goal ticks plays a goal-conditioned policy: every tick reports the goal distance and bound
        self.goal_bound_m = 3.0 if any(t.goal_far for t in self.ticks) else None

    def reset(self) -> None:
        self.t = 0
        self.resets += 1

    def step(self, obs: Observation) -> Perception:
        tick = self.ticks[self.i] if self.i < len(self.ticks) else ScriptedTick(False)
        self.i += 1
        h, w = self.image_hw
        heat = np.full((h, 3 * w), 0.1, np.float32)
        for b, hot in enumerate(tick.bins):
            if hot:
                heat[:, b * w : (b + 1) * w] = 1.0
        bin_ood = np.array(tick.bins)
        side = side_of(tick.bins)
        score = self.bound * (2.0 if tick.ood and not tick.onset else 0.5)
        if self.live_view:  # a working camera: the view changes as the robot moves or turns
            score *= 1.0 + 0.01 * (float(np.sum(np.abs(np.asarray(obs.pose, float)))) % 1.0)
        t = self.t
        self.t += 1
        onset = 4.0 if tick.onset else 1.0  # the onset channel's ratio against a bound of 2
        goal_d = None if self.goal_bound_m is None else (2.5 * self.goal_bound_m if tick.goal_far else 0.5 * self.goal_bound_m)
        return Perception(self.action, score, score, self.bound, tick.ood, heat, np.where(bin_ood, 2.0, 0.5), bin_ood, side, t,
                          onset, 2.0, goal_distance_m=goal_d, goal_bound_m=self.goal_bound_m)


@dataclass
class RecordingRobot:
    """A `Robot` that integrates its commands (within `Limits`) and records everything it is asked to do."""

    limits: Limits = field(default_factory=Limits)
    image_hw: tuple[int, int] = (48, 64)
    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t: float = 0.0
    commands: list[tuple[float, float]] = field(default_factory=list)
    stops: int = 0
    help_reasons: list[str] = field(default_factory=list)

    def observe(self) -> Observation:
        h, w = self.image_hw
        return Observation(images=np.zeros((3, h, w, 3), np.uint8), pose=self.pose.copy(), t=self.t)

    def command(self, v: float, omega: float) -> None:
        v, omega = self.limits.clamp(v, omega)
        self.commands.append((v, omega))
        self.pose = integrate(self.pose, v, omega, CONTROL_DT)
        self.t = round(self.t + CONTROL_DT, 6)

    def stop(self) -> None:
        self.stops += 1
        self.t = round(self.t + CONTROL_DT, 6)

    def request_help(self, reason: str) -> None:
        self.help_reasons.append(reason)
        self.stop()


@dataclass
class WalledRobot(RecordingRobot):
    """A `RecordingRobot` that also measures its free space (`RangeSensor`): walls are line segments
    ``((x1, y1), (x2, y2))``, seen along ``beams`` bearings all round out to ``reach_m`` — a test's stand-in for a
    depth camera or a laser, for the tree's guard. It never stops the robot itself: a guard that fails lets it
    drive through."""

    walls: list[tuple[tuple[float, float], tuple[float, float]]] = field(default_factory=list)
    beams: int = 72
    reach_m: float = 10.0

    def ranges(self) -> RangeScan:
        bearings = np.linspace(-np.pi, np.pi, self.beams, endpoint=False)
        x, y, yaw = self.pose
        out = np.full(self.beams, np.inf)
        for (x1, y1), (x2, y2) in self.walls:
            dx, dy = np.cos(yaw + bearings), np.sin(yaw + bearings)
            ex, ey = x2 - x1, y2 - y1
            den = dx * ey - dy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((x1 - x) * ey - (y1 - y) * ex) / den  # along the beam
                u = ((x1 - x) * dy - (y1 - y) * dx) / den  # along the wall
            hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1) & (t <= self.reach_m)
            out = np.where(hit, np.minimum(out, t), out)
        return RangeScan(bearings, out, 0.0, "test walls")

    def distance_to_walls(self) -> float:
        """The robot centre's distance to the nearest wall (for asserting that it kept clear)."""
        p = self.pose[:2]
        best = np.inf
        for a, b in self.walls:
            a, b = np.asarray(a, float), np.asarray(b, float)
            t = np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0.0, 1.0)
            best = min(best, float(np.linalg.norm(p - (a + t * (b - a)))))
        return best


class TreeHarness:
    """Tick a tree against a detection script and a recording robot.

    Args:
        tree: a tree name (``infer``, ``infer_blind``, ``il_only``) or a YAML/XML path.
        script: the detection script (or a ready `ScriptedPolicy`).
        params: tree parameter overrides (``t_max_tries``, ``rotate_deg``, ...).
        seed: seeds the blind tree's random choices.
        goal: the leg goal (x, y, yaw); by default far away, so the leg never ends.
        prefill: commands put in the action buffer first, as if the robot had been driving (v, ω) pairs.
        leg_path: the leg's path, ``(x, y)`` points; by default the straight line from the origin to the goal.
    """

    def __init__(self, tree: str | Path = "infer", script: str | ScriptedPolicy = "ok*20", params: dict | None = None,
                 seed: int = 0, goal: tuple[float, float, float] = (1000.0, 0.0, 0.0),
                 prefill: list[tuple[float, float]] | None = None, robot: RecordingRobot | None = None,
                 leg_path: list[tuple[float, float]] | None = None):
        import py_trees

        from .bt.loader import load_tree
        from .bt.services import GuardedRobot, Services, executive_blackboard
        from .recovery.action_buffer import ActionBuffer
        from .recovery.leg_path import LegPath
        from .recovery.memory import RecoveryMemory

        self.policy = script if isinstance(script, ScriptedPolicy) else ScriptedPolicy(script)
        self.robot = robot or RecordingRobot()
        self.guard = GuardedRobot(self.robot, self.robot.limits)
        self.services = Services(self.guard, self.policy, rng=np.random.default_rng([seed, 11]))
        self.root, self.source = load_tree(tree, self.services, params)
        self.tree = py_trees.trees.BehaviourTree(self.root)
        self.snapshot = py_trees.visitors.SnapshotVisitor()
        self.tree.visitors.append(self.snapshot)
        self.blackboard = executive_blackboard("TreeHarness")
        self.blackboard.goal = np.asarray(goal, float)
        self.blackboard.leg_path = LegPath.of(leg_path if leg_path is not None else [(0.0, 0.0), goal[:2]])
        self.blackboard.action_buffer = ActionBuffer()
        self.blackboard.recovery_memory = RecoveryMemory()
        for v, w in prefill or []:
            self.blackboard.action_buffer.push(v, w)
        self.statuses: list["py_trees.common.Status"] = []
        self.active: list[str] = []
        self.visited: list[dict[str, str]] = []
        self.tick_commands: list[tuple[float, float] | None] = []
        self.poses: list[np.ndarray] = []  # the robot's pose after each tick
        self._short = {n.id: n.name.rsplit(".", 1)[-1] for n in self.root.iterate()}

    def node(self, name: str) -> "py_trees.behaviour.Behaviour":
        """A node by its short name (the last part of its dotted name), e.g. ``"RecoveryRetry"``."""
        hits = [n for n in self.root.iterate() if n.name.rsplit(".", 1)[-1] == name or n.name == name]
        if len(hits) != 1:
            raise KeyError(f"{len(hits)} nodes named {name!r}")
        return hits[0]

    def tick(self, n: int = 1) -> "py_trees.common.Status":
        """Tick ``n`` times (each tick ends with one command or stop, as the runner does); returns the last status."""
        from .bt.services import tick_once

        for _ in range(n):
            before = len(self.robot.commands)
            tick_once(self.tree, self.guard)
            self.statuses.append(self.root.status)
            tip = self.root.tip()
            self.active.append(self._short[tip.id] if tip is not None else "")
            self.visited.append({self._short.get(uid, str(uid)): s.value for uid, s in self.snapshot.visited.items()})
            self.tick_commands.append(self.robot.commands[-1] if len(self.robot.commands) > before else None)
            self.poses.append(self.robot.pose.copy())
        return self.root.status

    def run(self, max_ticks: int = 200, until_help: bool = True) -> "TreeHarness":
        """Tick up to ``max_ticks`` (stopping early once help is requested, like the runner)."""
        for _ in range(max_ticks):
            self.tick()
            if until_help and self.help_reason is not None:
                break
        return self

    @property
    def events(self) -> list[tuple[float, str, str | None]]:
        return [(e.t_s, e.kind, e.detail) for e in self.services.events]

    @property
    def macro_actions(self) -> list[str]:
        """The recovery macro-actions started, in order."""
        return [e.detail or "" for e in self.services.events if e.kind == "recovery_action"]

    @property
    def commands(self) -> list[tuple[float, float]]:
        return list(self.robot.commands)

    @property
    def help_reason(self) -> str | None:
        return self.robot.help_reasons[-1] if self.robot.help_reasons else None

    def value(self, key: str) -> Any:
        """A blackboard value by key (``"/recovering"``, ``"/attempts"``...)."""
        import py_trees

        return py_trees.blackboard.Blackboard.get(key)
