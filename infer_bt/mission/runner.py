"""The mission runner: ticks a behaviour tree at 10 Hz of simulated time over a mission's legs.

Per tick: the tree ticks once (``Perceive`` steps the policy once; at most one command reaches the robot through
`GuardedRobot`), a tick that sent nothing holds the robot still (one command or stop per period, the `Robot`
timing contract), then the runner checks, in order: a perception fault or a failed tree (stop, ask for help with
the reason), help requested, a collision, the leg reached, the leg's time budget. Ctrl-C stops the robot and ends
the run as ``aborted``; an internal error stops it and ends it as ``error``. The summary is complete in every case.

Observers see each tick after it happened and never change it: they get the runner, read-only. An observer has any of
``on_start(runner)``, ``on_tick(runner)``, ``on_event(event)``, ``on_end(runner)`` (the Rerun logger, the live view).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import py_trees
from py_trees.common import Status

from ..bt.loader import build_tree, check_tree
from ..bt.navigation import FollowPolicy
from ..bt.services import Event, GuardedRobot, Services, StepRequest, executive_blackboard, tick_steps
from ..bt.tree_source import TreeSource, find_tree, read_tree
from ..recovery.action_buffer import ActionBuffer
from ..recovery.leg_path import LegPath
from ..recovery.memory import RecoveryMemory
from ..robot import CONTROL_DT, GroundTruth, Robot
from ..sim.flawed_robot import FlawedRobot, planned_route
from ..sim.robot import SimRobot
from ..sim.route import Route
from ..specfile import SpecError
from .realtime import STALE_S, RateKeeper, SensorWatchdog
from .robot_view import ObservedRobot, observed
from .route_file import route_from_waypoints
from .route_tracking import RouteTracker
from .schema import MissionSpec
from .summary import RunRecord, TraceWriter

WAYPOINT_OFF_ROUTE_M = 1.0  # how far beyond the route's half-width a leg's waypoint may lie


def leg_ends_m(mission: MissionSpec, route: Route) -> list[float]:
    """Route distance at which each leg ends (waypoints projected on the route); checked to increase, and each
    waypoint to lie on the route (within its half-width and `WAYPOINT_OFF_ROUTE_M`, between its ends)."""
    ends: list[float] = []
    for i, leg in enumerate(mission.legs):
        if leg.end_m is not None:
            s = leg.end_m
        else:
            wp = np.asarray(leg.waypoint, float)
            k, s, lateral = route.project(wp)
            off = abs(lateral) - float(route.half_width[k])
            if not (0.0 <= s <= route.length + WAYPOINT_OFF_ROUTE_M) or off > WAYPOINT_OFF_ROUTE_M:
                raise mission.error(("legs", i, "waypoint"), f"[{wp[0]:g}, {wp[1]:g}] is not on the route: the nearest "
                                    f"route point, at {route.s[k]:.1f} m, is {np.hypot(*(route.pts[k] - wp)):.1f} m "
                                    f"away, and the route is {2 * float(route.half_width[k]):.1f} m wide there")
        if ends and s <= ends[-1]:
            raise mission.error(("legs", i, "waypoint"), f"leg {leg.name!r} ends at {s:.1f} m along the route, not after the previous leg")
        ends.append(float(s))
    return ends


LEG_PATH_STEP_M = 0.5
LEG_PATH_MARGIN_M = 5.0  # before the leg's start and past its end: a robot backed up or overshooting still finds it


def check_route(mission: MissionSpec, seed: int | None = None) -> None:
    """The legs fit the mission's route: its route file's (`mission_route`; its goal views readable and on it), else
    the one its world builds with ``seed`` (default: its own). Each waypoint on it, the legs in order and within its
    length (`leg_ends_m`; only the route is built, not the world). Raises `SpecError` at the leg's or the route
    file's line."""
    from ..sim.route import build_route

    seed = mission.seed if seed is None else seed
    route = mission_route(mission)
    if route is not None:
        from .route_file import check_goal_view_poses, goal_views_folder, read_goal_view_table

        path = mission.route_path()
        folder = goal_views_folder(path) if path is not None else None
        if folder is not None:  # a route folder's views: readable, and of the route's drive
            _, s_views, poses = read_goal_view_table(folder)
            if poses is not None:
                check_goal_view_poses(route, s_views, poses, folder)
        ends = leg_ends_m(mission, route)
        for i, end in enumerate(ends):
            if end > route.length + 1e-6:
                raise mission.error(("legs", i), f"leg {mission.legs[i].name!r} ends at {end:g} m, past the route "
                                    f"file's end ({route.length:.1f} m)")
    elif any(leg.waypoint is not None for leg in mission.legs):
        leg_ends_m(mission, build_route(mission.world.segments, np.random.default_rng([seed, 0])))


def mission_route(mission: MissionSpec) -> Route | None:
    """The route of the mission's route file (None: it has none). Raises `SpecError` at the mission's ``route``
    line when the file is missing, or at the file's own line when a value in it is bad."""
    from .route_file import read_route_file

    path = mission.route_path()
    if path is None:
        return None
    if not os.path.isfile(path):
        raise mission.error(("route",), f"no route file {str(path)!r}")
    return read_route_file(path)


def leg_path(route: Route, start_m: float, end_m: float) -> LegPath:
    """The leg's path for the tree (``/leg_path``, read by `RouteTurns` and a sidestep's pass along the route):
    centreline points every `LEG_PATH_STEP_M` from the leg's start to its end, with a margin either side."""
    s = np.arange(start_m - LEG_PATH_MARGIN_M, end_m + LEG_PATH_MARGIN_M + 1e-9, LEG_PATH_STEP_M)
    return LegPath.of([route.pose_at(float(si))[:2] for si in s])


def mission_tree(mission: MissionSpec, tree: str | Path | None = None) -> tuple[TreeSource, list[str]]:
    """Read and check the tree a mission runs, its parameters set from the tree's defaults and the mission's overrides.

    The mission's own tree must declare every key the mission sets. A tree given in its place (``--tree``, ``eval
    --trees``) takes the overrides it declares; the names of those it does not are returned, to say so.

    Raises:
        SpecError: at the mission's line for an unknown tree or a key its tree does not declare; at the line where a
            value was set when the tree cannot use it.
    """
    own = tree is None or str(tree) == mission.tree
    try:
        src = read_tree(find_tree(mission.tree if tree is None else tree))
    except SpecError as e:
        if own:
            raise mission.error(("tree",), e.message if e.path == mission.tree else str(e)) from None
        raise
    overrides = mission.tree_parameters()
    dropped = [] if own else [k for k in overrides if k not in src.parameters]
    check_tree(src, {k: v for k, v in overrides.items() if k not in dropped})
    return src, dropped


def n_consecutive(src: TreeSource) -> int | None:
    """The detection debounce a checked tree runs with (None when the tree has no such parameter)."""
    s = src.effective.get("n_consecutive")
    return None if s is None else int(s.value)


def load_policy(name: str, mission: MissionSpec | None = None, detector: str | None = None):
    """Load an OODAwarePolicy (with its calibrated ``detector``, or the mission's, or the folder's default); a folder
    that passed `check_policy` and still fails to load (a checkpoint whose contents do not fit the model) is bad
    input at the mission's ``policy`` field, not an internal error."""
    from ..ood.policy import OODAwarePolicy

    detector = detector or (mission.detector if mission is not None else None)
    try:
        return OODAwarePolicy.load(name, detector)
    except (OSError, ValueError, KeyError, TypeError, RuntimeError, EOFError) as e:
        msg = f"model {name!r} cannot be loaded: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
        if mission is None:
            raise SpecError(name, None, "model", msg) from None
        raise mission.error(("policy",), msg) from None


def check_policy(mission: MissionSpec, src: TreeSource) -> None:
    """The mission's policy names a complete model folder, and the mission's detection fields (with the debounce of
    its checked tree ``src``) fit its calibrated band (`check_detection`; band.json is read without torch).

    Raises:
        SpecError: naming the mission's ``policy`` field, when the model is not there.
    """
    from ..ood.band import FunctionalBand
    from ..ood.model_folder import (
        ModelFolderError,
        check_detector,
        check_folder,
        detector_files,
        missing_files,
        policy_folder,
    )

    folder = policy_folder(mission.policy)
    missing = missing_files(folder)
    if missing:
        raise mission.error(("policy",), f"no model {mission.policy!r}: {folder} lacks {' and '.join(missing)} (a shipped "
                            "name such as 'default', or a folder from infer-bt train and infer-bt calibrate)")
    try:
        cal = check_folder(folder)
    except ModelFolderError as e:
        raise mission.error(("policy",), f"model {mission.policy!r} cannot be used: {e}") from None
    check_goal_fields(mission, bool(cal.get("goal")))
    entry = cal
    if mission.detector is not None:  # the default's files were checked above
        try:
            entry = check_detector(folder, cal, mission.detector, skip=detector_files(cal.get("score")))
        except ModelFolderError as e:
            raise mission.error(("detector",), f"model {mission.policy!r}: {e}") from None
    change = entry.get("change")  # band.json's top-level entry, or the named detector's (`detector_entry`)
    check_detection(mission, src, FunctionalBand.from_dict(entry["band"]), change.get("hold") if change else None)


def check_goal_fields(mission: MissionSpec, goal_conditioned: bool) -> None:
    """A path follower never sees a goal: an ``infeasible_goal`` failure, a leg's ``goal_every_m`` or
    ``detection.goal_check`` is refused at its line rather than silently ignored."""
    if goal_conditioned:
        return
    for i, f in enumerate(mission.failures):
        if f.type == "infeasible_goal":
            raise mission.error(("failures", i, "type"), f"infeasible_goal needs a goal-conditioned policy (gnm); "
                                f"policy {mission.policy!r} follows a path and would never see the goal")
    if mission.detection.goal_check is not None:
        raise mission.error(("detection", "goal_check"), f"a goal check needs a goal-conditioned policy (gnm); "
                            f"policy {mission.policy!r} follows a path and has none")
    for i, leg in enumerate(mission.legs):
        if leg.goal_every_m is not None:
            raise mission.error(("legs", i, "goal_every_m"), f"goal views need a goal-conditioned policy (gnm); "
                                f"policy {mission.policy!r} follows a path")


def check_detection(mission: MissionSpec, src: TreeSource, band, change_hold: int | None = None) -> None:
    """The band is calibrated with the policy; a mission may restate its α/T but not change them silently, nor
    debounce less than the band counts an alarm (``band.run``), nor more than the change channel holds an appearance
    (``change_hold``: it would never be confirmed). ``band`` None (a scripted policy) checks nothing."""
    det = mission.detection
    if band is None:
        return
    n = n_consecutive(src)
    if det.alpha is not None and abs(det.alpha - band.alpha) > 1e-9:
        raise mission.error(("detection", "alpha"), f"the policy's band is calibrated at alpha={band.alpha:g}; "
                            f"recalibrate (infer-bt calibrate --alpha {det.alpha:g}) or drop the field")
    if det.chunk is not None and det.chunk != band.T:
        raise mission.error(("detection", "chunk"), f"the policy's band has T={band.T}; recalibrate with "
                            f"--chunk {det.chunk} or drop the field")
    run = getattr(band, "run", 1)
    if n is not None and n < run:  # a shorter debounce than the band was fitted for would void its false-alarm rate
        setting = src.effective["n_consecutive"]
        raise setting.error(f"the policy's band is calibrated for alarms of {run} consecutive ticks; set "
                            f"n_consecutive to at least {run} or recalibrate with --debounce {n}")
    if n is not None and change_hold is not None and n > change_hold:
        setting = src.effective["n_consecutive"]
        raise setting.error(f"the policy's change channel holds an appearance for {change_hold} ticks, so "
                            f"{n} consecutive ticks would never confirm one; set n_consecutive to at most "
                            f"{change_hold} or recalibrate with --change-hold {n}")


class MissionRunner:
    """One run of a mission with a tree. Build it, then `run()`; attributes stay readable for observers."""

    def __init__(self, mission: MissionSpec, tree: str | Path | None = None, seed: int | None = None, policy=None,
                 render: bool = True, trace: str | Path | None = None, observers: list | None = None,
                 renderer: str = "compiled", source: tuple[TreeSource, list[str]] | None = None,
                 robot: Robot | None = None, route: Route | None = None, goal_views=None,
                 realtime: bool | None = None, stale_s: float = STALE_S):
        """Args:
            robot: the robot to drive (None: the built-in simulator, `SimRobot`, of the mission's world). Any object
                with the four `Robot` methods; a `RangeSensor` feeds the guard, a `GroundTruth` the summary.
            route: the route the legs are on, in the robot's odometry frame (None: the mission's route file, else
                the route its world spec lays out with the seed).
            goal_views: for a goal-conditioned policy on ``robot``: ``(every_m, start_m, end_m) -> (images
                [G, 3, H, W, 3], route progress [G])``, the leg's goal chain (the simulator renders its own).
            realtime: hold the control rate in wall time (`RateKeeper`; None: on a robot, not in the simulator).
            stale_s: a sensor the robot reports silent this long (`robot.SensorHealth`) stops the run.
        """
        self.mission = mission
        self.seed = mission.seed if seed is None else seed
        self.tree_name = str(tree or mission.tree)
        # ``source``: what `mission_tree(mission, tree)` returned, when the caller has it already
        self.source, self.dropped_parameters = source or mission_tree(mission, tree)
        self.n_consecutive = n_consecutive(self.source)
        if policy is None:
            check_policy(mission, self.source)  # bad input (exit 2) before anything is loaded: the model and its band
            check_route(mission, self.seed)
            policy = load_policy(mission.policy, mission)
        else:
            change = getattr(getattr(policy, "alarm", None), "change", None)
            check_detection(mission, self.source, getattr(policy, "band", None), change.hold if change else None)
        self.policy = policy
        if hasattr(self.policy, "goal_check_detects"):  # set on every run: a worker's shared policy serves many missions
            self.policy.goal_check_detects = mission.detection.goal_check == "detect"
        rig = self.policy.model.cfg.rig() if hasattr(self.policy, "model") else None
        topics = getattr(getattr(robot, "topics", None), "cameras", None)  # a ROS 2 robot's camera topics
        if rig is not None and topics is not None and len(topics) != rig.cameras:
            raise mission.error(("ros2", "cameras"), f"{len(topics)} camera topics for a policy of {rig.cameras} "
                                f"camera{'s' if rig.cameras > 1 else ''}")
        route = route or mission_route(mission)  # a route file: the same code path as on a robot
        planned = None
        if robot is None:
            flaws = mission.realism
            sim_args: dict[str, Any] = dict(seed=self.seed, failures=mission.failures, rig=rig, render=render,
                                            renderer=renderer)
            self.robot: SimRobot | ObservedRobot = (SimRobot(mission.world, **sim_args) if flaws.ideal else
                                                    FlawedRobot(mission.world, realism=flaws, **sim_args))
            planned = None if route is not None else planned_route(self.robot.world.route, flaws.route, self.seed)
            self.route = route or (route_from_waypoints(planned[0]) if planned is not None else self.robot.world.route)
        else:  # the route given: a route file, else the route the mission's world spec lays out (not the world)
            if route is None:
                from ..sim.route import build_route

                route = build_route(mission.world.segments, np.random.default_rng([self.seed, 0]))
            self.robot, self.route = (robot if isinstance(robot, SimRobot) else observed(robot)), route
        route_file = mission.route_path()
        if goal_views is None and route_file is not None:  # a route file's recorded goal views, if any
            from .route_file import check_goal_view_poses, goal_views_between, goal_views_folder, read_goal_view_table

            folder = goal_views_folder(route_file)
            if folder is not None:
                views, s_views, poses = read_goal_view_table(folder)
                if poses is not None:
                    check_goal_view_poses(self.route, s_views, poses, folder)
                goal_views = goal_views_between(views, s_views)
        self.goal_views = goal_views or getattr(self.robot, "route_goal_views", None)
        self.truth: GroundTruth | None = self.robot if isinstance(self.robot, GroundTruth) else None  # for the summary
        self.ends_m = leg_ends_m(mission, self.route)
        if robot is None and planned is not None:  # a leg's end_m is a distance along the world: the planner's own
            at = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(planned[0], axis=0).T))])
            self.ends_m = [float(np.interp(e, planned[1], at)) if leg.end_m is not None else e
                           for e, leg in zip(self.ends_m, mission.legs)]
        self.tracker = RouteTracker(self.route.pts[::4], mission.odometry_tolerance) if mission.aligned() else None
        self.rate = RateKeeper() if (realtime if realtime is not None else robot is not None) else None
        self.watchdog = SensorWatchdog(stale_s)
        self.guard = GuardedRobot(self.robot, getattr(self.robot, "limits", None))
        self.services = Services(self.guard, self.policy, rng=np.random.default_rng([self.seed, 11]), on_event=self._event)
        py_trees.blackboard.Blackboard.clear()  # process-global: no key of an earlier tree leaks into this run
        self.root = build_tree(self.source, self.services)
        self.tree = py_trees.trees.BehaviourTree(self.root)
        self.snapshot = py_trees.visitors.SnapshotVisitor()
        self.tree.visitors.append(self.snapshot)
        self.bb = executive_blackboard("MissionRunner")
        self.bb.action_buffer = ActionBuffer()
        self.bb.recovery_memory = RecoveryMemory()
        self.rec = RunRecord(mission=mission.name, tree=self.source.name or self.tree_name, seed=self.seed,
                             policy=mission.policy if policy is None else getattr(policy, "name", "custom"),
                             detector=getattr(self.policy, "detector_name", None),
                             world=mission.world.model_dump(mode="json"))
        self.trace_path = trace
        self.observers = list(observers or [])
        self.leg_i = 0
        self.leg_t0 = 0.0
        self.done = False
        self.stop_reason: str | None = None  # set by request_stop (a signal handler): the loop ends the run

    # --- events ---------------------------------------------------------------------------------------------
    def _event(self, ev: Event) -> None:
        self.rec.event(ev.t_s, ev.kind, ev.detail)
        self._notify("on_event", ev)

    def _notify(self, hook: str, arg) -> None:
        for o in self.observers:
            fn = getattr(o, hook, None)
            if fn is not None:
                fn(arg)

    def _emit(self, kind: str, detail: str | None = None) -> None:
        self.services.now = self.robot.t
        self.services.event(kind, detail)

    # --- legs -----------------------------------------------------------------------------------------------
    def _leg_in_odometry(self) -> None:
        """The leg's goal and path, as the tree reads them against its odometry pose: through the tracker's transform
        when the executive aligns the route, else as given (both sampled on the route once per leg, `_start_leg`)."""
        goal, path = self._leg_on_route
        if self.tracker is not None:
            goal, path = self.tracker.to_odom(goal), LegPath.of(self.tracker.points_to_odom(path.pts))
            self.bb.goal_tolerance_m = self.tracker.along_m
        self.bb.goal, self.bb.leg_path = goal, path

    def _track_route(self) -> None:
        """Move the tracker on by this tick's odometry (and localiser), and the leg with it."""
        obs = self.services.observation
        if self.tracker is None or obs is None or self.done:
            return
        p = self.perception()
        following = isinstance(self.root.tip(), FollowPolicy) and p is not None and not bool(p.ood)
        if self.tracker.update(obs.pose, obs.map_pose, following, CONTROL_DT):
            self._leg_in_odometry()
        else:
            self.bb.goal_tolerance_m = self.tracker.along_m

    def _start_leg(self) -> None:
        start_m = self.ends_m[self.leg_i - 1] if self.leg_i else 0.0
        self._leg_on_route = (np.asarray(self.route.pose_at(self.ends_m[self.leg_i]), float),
                              leg_path(self.route, start_m, self.ends_m[self.leg_i]))
        self._leg_in_odometry()
        self.bb.leg_reached = False
        self.leg_t0 = self.robot.t
        self.policy.reset()
        if getattr(self.policy, "goal_conditioned", False):
            every = self.mission.legs[self.leg_i].goal_every_m or self.policy.model.cfg.goals_every_m
            if self.goal_views is None:
                raise ValueError("a goal-conditioned policy on this robot needs the leg's goal views (goal_views=)")
            self.policy.follow_goal_views(*self.goal_views(every, start_m, self.ends_m[self.leg_i]))

    def _end_leg(self, outcome: str) -> None:
        leg = self.mission.legs[self.leg_i]
        self.rec.legs.append({"name": leg.name, "outcome": outcome, "time_s": round(self.robot.t - self.leg_t0, 2)})

    def _finish(self, outcome: str, reason: str | None = None, leg_outcome: str | None = None) -> None:
        if leg_outcome and self.leg_i < len(self.mission.legs):
            self._end_leg(leg_outcome)
        self.rec.outcome, self.rec.reason = outcome, reason
        self.done = True

    # --- the loop -------------------------------------------------------------------------------------------
    def active(self) -> str:
        tip = self.root.tip()
        return tip.name.rsplit(".", 1)[-1] if tip is not None else ""

    def step(self) -> None:
        """One tick of the tree and the checks that follow it (a silent sensor first: then nothing is ticked)."""
        for _ in self.step_requests():
            pass  # a step nobody serves: Perceive steps the policy itself

    def step_requests(self) -> Iterator[StepRequest]:
        """`step` as a generator: it yields the policy steps the tick hands out (`StepRequest`, only when the
        services are ``batched``) and resumes once each is served (`mission.lockstep`)."""
        stale = self.watchdog.check(self.robot)
        if stale is not None:
            self.guard.new_tick()
            self.guard.request_help(stale)
            self._emit("get_help", stale)
            self._finish("help_requested", stale, "help_requested")
            self._notify("on_tick", self)
            return
        yield from tick_steps(self.tree, self.guard)
        self._track_route()
        sim: Any = self.truth  # the simulator's own calls below (a robot without ground truth has no failures)
        for ev in sim.pop_failure_events() if sim is not None else ():
            self.rec.failures.append(ev.as_dict())
            chain = getattr(self.policy, "goal_chain", None)
            if ev.type == "infeasible_goal" and chain is not None:  # the simulator hands the policy a goal it cannot reach
                chain.replace_rest(sim.infeasible_goal_view())
        p = self.perception()
        self.rec.track_tick(self.robot.t, self.robot.pose, p and p.score, p and p.bound, p and p.kl, p and bool(p.ood))
        if self.writer:
            self.writer.write(self.trace_row(p))
        if self.root.status == Status.FAILURE and self.guard.help_reason is None:
            tip = self.root.tip()
            reason = self.services.fault or \
                f"the tree failed at {self.active() or self.root.name}: {tip.feedback_message if tip else ''}"
            self.robot.request_help(reason)
            self.guard.help_reason = reason
            self._emit("get_help", reason)
        if self.guard.help_reason is not None:
            self._finish("help_requested", self.guard.help_reason, "help_requested")
        elif self.truth is not None and self.truth.collision is not None:
            c = self.truth.collision
            self._emit("collision", c.kind)
            self._finish("collision", f"collided with {c.kind} at t={c.t_s:.1f} s", "collision")
        elif self.bb.leg_reached:
            self._end_leg("completed")
            self._emit("leg_done", self.mission.legs[self.leg_i].name)
            self.leg_i += 1
            if self.leg_i == len(self.mission.legs):
                self._finish("completed")
            else:
                self._start_leg()
        elif self.robot.t - self.leg_t0 > self.mission.legs[self.leg_i].time_budget_s + 1e-9:
            leg = self.mission.legs[self.leg_i]
            self._finish("timeout", f"leg {leg.name!r} exceeded its {leg.time_budget_s:g} s budget", "timeout")
        self._notify("on_tick", self)  # after the checks, so observers see every event of this tick

    def _realism_summary(self) -> dict | None:
        """The flaws the run had (None in the ideal world) and, when the route was aligned, the odometry's error at
        the end against the truth and the route tracker's (both in metres)."""
        if not isinstance(self.robot, FlawedRobot):
            return None
        out: dict = {"preset": self.mission.realism.preset}
        truth = self.robot.pose[:2]
        out["odometry_error_m"] = round(float(np.hypot(*(self.robot.odometry.pose[:2] - truth))), 3)
        if self.tracker is not None:
            out["tracked_error_m"] = round(float(np.hypot(*(self.tracker.to_map(self.robot.odometry.pose)[:2] - truth))), 3)
            out["route_fits"] = self.tracker.fits
        return out

    def request_stop(self, reason: str) -> None:
        """End the run before the next tick, as Ctrl-C does (robot stopped, summary complete); safe from a signal
        handler, since the loop acts on it between ticks."""
        self.stop_reason = reason

    def perception(self):
        """This tick's Perception (None before the first)."""
        return self.bb.get("perception") if self.bb.exists("perception") else None

    def trace_row(self, p) -> dict:
        row = {"tick": self.robot.ticks, "t_s": round(self.robot.t, 2), "pose": np.round(self.robot.pose, 4).tolist(),
               "cmd": [round(c, 4) for c in self.guard.last_command], "kl": None, "score": None, "bound": None,
               "ood": None, "bin_scores": None, "bin_ood": None, "active": self.active()}
        if p is not None:
            row.update(kl=round(p.kl, 4), score=round(p.score, 4), bound=round(p.bound, 4), ood=bool(p.ood),
                       bin_scores=[round(float(b), 4) for b in p.bin_scores], bin_ood=[bool(b) for b in p.bin_ood])
            if p.onset is not None:  # calibrations with an onset channel (additive keys)
                row.update(onset=round(p.onset, 4),
                           onset_bound=round(p.onset_bound, 4) if np.isfinite(p.onset_bound) else None)
            if p.goal_distance_m is not None:  # goal-conditioned policies (additive keys)
                row.update(goal_distance_m=round(p.goal_distance_m, 3), goal_index=p.goal_index)
                if p.goal_since_m is not None:
                    row.update(goal_since_m=round(p.goal_since_m, 3))
            if p.change is not None:  # calibrations with a change channel (additive keys)
                row.update(change=round(p.change, 4), change_held=bool(p.change_held),
                           change_bound=round(p.change_bound, 4) if np.isfinite(p.change_bound) else None)
        return row

    def run(self) -> RunRecord:
        """Run to the end: `begin`, `tick` until done, `end` (the summary is complete whatever ends it)."""
        self.begin()
        try:
            while not self.done:
                for _ in self.tick():
                    pass  # a step nobody serves: Perceive steps the policy itself
        finally:
            self.end()
        return self.rec

    def begin(self) -> None:
        """Open the trace, tell the observers, start the first leg (a fault here ends the run, `fail`)."""
        self.writer = TraceWriter(self.trace_path) if self.trace_path else None
        self._started = time.perf_counter()
        try:
            self._notify("on_start", self)
            self._start_leg()
        except BaseException as e:  # noqa: BLE001 - `fail` ends the run on Ctrl-C or an error, re-raises the rest
            self.fail(e)

    def tick(self) -> Iterator[StepRequest]:
        """One control period, as a generator of the steps it hands out (`step_requests`): a stop asked for ends
        the run, a robot holds the rate, and any fault ends the run (`fail`)."""
        try:
            if self.stop_reason is not None:
                raise KeyboardInterrupt(self.stop_reason)
            if self.rate is not None:
                self.rate.wait()
            yield from self.step_requests()
        except BaseException as e:  # noqa: BLE001 - `fail` ends the run on Ctrl-C or an error, re-raises the rest
            self.fail(e)

    def fail(self, e: BaseException) -> None:
        """End the run on ``e``, the robot stopped: Ctrl-C (or a stop asked for) as ``aborted``, anything else as
        ``error``; the summary is still complete. Anything but those two propagates (a generator closed, exit)."""
        if isinstance(e, KeyboardInterrupt):
            self.robot.stop()
            self._finish("aborted", str(e) or "interrupted by the user", "aborted")
        elif isinstance(e, Exception):  # an internal error still stops the robot and writes the summary
            self.robot.stop()
            self._finish("error", f"internal error: {type(e).__name__}: {e}", "error")
        else:
            raise e

    def end(self) -> RunRecord:
        """Close the trace, complete the summary, tell the observers; the record."""
        try:
            if self.writer:
                self.writer.close()
        finally:
            self.rec.distance_m, self.rec.sim_time_s, self.rec.ticks = self.robot.distance_m, self.robot.t, self.robot.ticks
            self.rec.wall_time_s = time.perf_counter() - self._started
            if self.services.steps:
                self.rec.step_ms = round(1000 * self.services.step_s / self.services.steps, 3)
            self.rec.sites = [dict(s) for s in self.robot.world.sites] if self.robot.world is not None else []
            self.rec.ground_truth = self.truth is not None
            self.rec.realtime = self.rate.summary() if self.rate is not None else None
            self.rec.realism = self._realism_summary()
            self._notify("on_end", self)
        return self.rec


def run_mission(mission: MissionSpec, tree: str | Path | None = None, seed: int | None = None, policy=None,
                trace: str | Path | None = None, observers: list | None = None) -> tuple[RunRecord, MissionRunner]:
    """Build and run; returns the record and the runner (for its robot, trajectory, events)."""
    runner = MissionRunner(mission, tree, seed, policy, trace=trace, observers=observers)
    return runner.run(), runner
