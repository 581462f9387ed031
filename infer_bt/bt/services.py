"""`Services`: what behaviours act through — the robot, the policy, the run's event log, a seeded rng.

Blackboard ports carry the data that flows between nodes (the perception, streaks, the action buffer); the services
are the dependencies that do not flow (hardware, the model). The loader injects one `Services` into every project
behaviour through the node registry (``functools.partial``), the way BT.CPP injects a node handle.

`GuardedRobot` is the one door to the robot: every command is clamped to the platform limits and a non-finite one
becomes a stop, and it counts actuations so the runner can guarantee exactly one command or stop per tick (the
`Robot` timing contract) — a second command in the same tick is dropped and counted, never sent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np
import py_trees

from ..robot import Limits, Observation, RangeScan, RangeSensor, Robot


class PolicyLike(Protocol):
    """The `OODAwarePolicy` interface (also implemented by `infer_bt.testing.ScriptedPolicy`)."""

    def step(self, obs: Observation): ...

    def reset(self) -> None: ...


@dataclass
class Event:
    t_s: float
    kind: str
    detail: str | None = None


class GuardedRobot:
    """Wraps a `Robot`: limits enforced, non-finite commands refused, one actuation per tick."""

    def __init__(self, robot: Robot, limits: Limits | None = None):
        self.robot = robot
        self.limits = limits or getattr(robot, "limits", None) or Limits()
        self.actuated = False
        self.dropped = 0
        self.refused = 0
        self.last_command: tuple[float, float] = (0.0, 0.0)
        self.help_reason: str | None = None

    def new_tick(self) -> None:
        self.actuated = False

    def observe(self) -> Observation:
        return self.robot.observe()

    def command(self, v: float, omega: float) -> None:
        if self.actuated:
            self.dropped += 1
            return
        if not (np.isfinite(v) and np.isfinite(omega)):
            self.refused += 1
            self.stop()
            return
        v, omega = self.limits.clamp(v, omega)
        self.actuated = True
        self.last_command = (v, omega)
        self.robot.command(v, omega)

    def stop(self) -> None:
        if self.actuated:
            self.dropped += 1
            return
        self.actuated = True
        self.last_command = (0.0, 0.0)
        self.robot.stop()

    def hold(self) -> None:
        """Stop for this period unless something already actuated this tick."""
        if not self.actuated:
            self.stop()

    def request_help(self, reason: str) -> None:
        """Stop and ask for help (once per tick at most; the robot's own request also stops it)."""
        self.help_reason = reason
        if self.actuated:
            self.dropped += 1
            return
        self.actuated = True
        self.last_command = (0.0, 0.0)
        self.robot.request_help(reason)


@dataclass
class Services:
    """Dependencies shared by a tree's behaviours.

    Attributes:
        robot: the guarded robot.
        policy: the OOD-aware policy (or a scripted stand-in).
        rng: seeded generator for the blind tree's random choices.
        now: the time of the latest observation (set by ``Perceive``).
        fault: why perception failed (set by ``Perceive``; the runner asks for help with it).
        observation: the latest observation (set by ``Perceive``; read by observers such as the Rerun logger).
        events: what happened, in order (detections, recovery actions, recoveries, help).
        on_event: optional observer called with each new event (run summary, live view, Rerun).
        step_s, steps: wall time spent in the policy's step and how many steps (the run summary's ``step_ms``).
        batched: ``Perceive`` hands its step out (yields a `StepRequest` from the tree's tick) instead of stepping
            the policy itself: a lockstep driver (`mission.lockstep`) serves many trees' steps in one forward.

    `ranges` is the guard's sensor: the robot's range sensor or the policy's estimate (never the simulator's truth).
    """

    robot: GuardedRobot
    policy: PolicyLike
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    now: float = 0.0
    fault: str | None = None
    observation: Observation | None = None
    events: list[Event] = field(default_factory=list)
    on_event: Callable[[Event], None] | None = None
    step_s: float = 0.0
    steps: int = 0
    batched: bool = False
    _scan: tuple[float, RangeScan | None] | None = field(default=None, repr=False)

    def ranges(self) -> RangeScan | None:
        """What the robot perceives of its free space now (for the guarded macro-actions): the robot's own range
        sensor when it has one (`RangeSensor`), else the policy's estimate from the latest camera images
        (``policy.range_scan``: the model folder's free-space net), else None. Computed once per tick, and only when asked."""
        if self._scan is not None and self._scan[0] == self.now:
            return self._scan[1]
        robot = self.robot.robot
        scan = None
        if isinstance(robot, RangeSensor):
            scan = robot.ranges()
        elif self.observation is not None and hasattr(self.policy, "range_scan"):
            scan = self.policy.range_scan(self.observation)
        self._scan = (self.now, scan)
        return scan

    def event(self, kind: str, detail: str | None = None) -> None:
        ev = Event(round(self.now, 2), kind, detail)
        self.events.append(ev)
        if self.on_event is not None:
            self.on_event(ev)

    def events_since(self, t_s: float, kind: str) -> list[Event]:
        return [e for e in self.events if e.kind == kind and e.t_s >= t_s - 1e-9]


class StepRequest:
    """A policy step handed out of a tree's tick (`Services.batched`): ``Perceive`` fills ``observation`` (or
    ``error``, when observing failed) and yields it; whoever serves it sets ``perception`` (or ``error``, when the
    step raised) and the seconds the step took, then resumes the tick. A request left unserved is stepped by
    ``Perceive`` itself."""

    __slots__ = ("policy", "observation", "perception", "error", "seconds")

    def __init__(self, policy: PolicyLike):
        self.policy = policy
        self.observation: Observation | None = None
        self.perception: Any = None  # the policy's Perception, once served
        self.error: BaseException | None = None
        self.seconds = 0.0


def tick_once(tree: "py_trees.trees.BehaviourTree", guard: GuardedRobot) -> None:
    """One control period: tick the tree; a tick that sent nothing holds the robot still (one command or stop per
    period, the `Robot` timing contract). The runner, the test harness and the benchmark all tick through here."""
    for _ in tick_steps(tree, guard):
        pass  # a request nobody serves: Perceive steps the policy itself


def tick_steps(tree: "py_trees.trees.BehaviourTree", guard: GuardedRobot):
    """`tick_once` as a generator: it yields each `StepRequest` the tick hands out (none unless the tree's services
    are ``batched``), and resumes once it is served."""
    guard.new_tick()
    yield from _tick(tree)
    if not guard.actuated:
        guard.stop()


def _tick(tree: "py_trees.trees.BehaviourTree"):
    """`BehaviourTree.tick` (without its one-shot handlers), its second walk over every node for "full" visitors
    skipped when there are none (a recursive generator over the whole tree, a third of the informed tree's tick);
    a `StepRequest` a node yields is passed on, not visited."""
    full = [v for v in tree.visitors if v.full]
    partial = [v for v in tree.visitors if not v.full]
    for handler in tree.pre_tick_handlers:
        handler(tree)
    for visitor in tree.visitors:
        visitor.initialise()
    for node in tree.root.tick():
        if isinstance(node, StepRequest):
            yield node
            continue
        for visitor in partial:
            node.visit(visitor)
    if full:
        for node in tree.root.iterate():
            for visitor in full:
                node.visit(visitor)
    for visitor in tree.visitors:
        visitor.finalise()
    for handler in tree.post_tick_handlers:
        handler(tree)
    tree.count += 1


def executive_blackboard(name: str) -> "py_trees.blackboard.Client":
    """The blackboard client of whoever drives a tree: writes the leg ``goal``, ``goal_tolerance_m`` and
    ``leg_path``, the ``action_buffer``, the ``recovery_memory`` and ``leg_reached``; reads the ``perception``."""
    bb = py_trees.blackboard.Client(name=name)
    for key in ("goal", "goal_tolerance_m", "leg_path", "action_buffer", "recovery_memory", "leg_reached"):
        bb.register_key(key, access=py_trees.common.Access.WRITE, remap_to="/" + key)
    bb.register_key("perception", access=py_trees.common.Access.READ, remap_to="/perception")
    return bb
