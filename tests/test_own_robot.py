"""Any `Robot` runs a mission through the runner: a user's class with the four methods, and nothing a simulator knows,
drives the same run as the built-in simulator; the summary says it had no ground truth."""

import numpy as np
import pytest

from infer_bt.mission.robot_view import ObservedRangeRobot, ObservedRobot, observed
from infer_bt.mission.runner import MissionRunner
from infer_bt.mission.schema import load_mission
from infer_bt.robot import Observation, RangeScan
from infer_bt.sim.robot import SimRobot


class PlainRobot:
    """A user's robot: observe, command, stop, request_help, and its limits. Here it drives a simulator underneath,
    but hands on only what a real robot has: images, the odometry pose and the time."""

    def __init__(self, sim: SimRobot):
        self._sim = sim
        self.limits = sim.limits
        self.help: str | None = None

    def observe(self) -> Observation:
        o = self._sim.observe()
        return Observation(images=o.images, pose=o.pose, t=o.t)  # no extras: no ground truth

    def command(self, v: float, omega: float) -> None:
        self._sim.command(v, omega)

    def stop(self) -> None:
        self._sim.stop()

    def request_help(self, reason: str) -> None:
        self.help = reason
        self._sim.request_help(reason)


def test_a_robot_of_ones_own_drives_the_same_run_as_the_simulator():
    mission = load_mission("nf2_dead_end")
    sim_run = MissionRunner(mission)
    expected = sim_run.run().as_dict()
    sim = SimRobot(mission.world, seed=mission.seed, failures=mission.failures, rig=sim_run.policy.model.cfg.rig())
    own = PlainRobot(sim)
    runner = MissionRunner(mission, policy=sim_run.policy, robot=own, route=sim.world.route)
    got = runner.run().as_dict()
    assert got["outcome"] == expected["outcome"] == "help_requested"
    assert got["reason"] == expected["reason"] and own.help == expected["reason"]
    assert got["events"] == expected["events"] and got["ticks"] == expected["ticks"]
    assert got["sim_time_s"] == expected["sim_time_s"]
    # the pose a robot reports is the one it observed at the tick's start: the simulator's own, one period behind
    assert got["track"]["pose"][1:] == expected["track"]["pose"][:-1]
    assert abs(got["distance_m"] - expected["distance_m"]) < 0.05  # odometry's path, not the simulator's own sum
    # what only the simulator knows is absent, and the summary says so
    assert got["ground_truth"] is False and got["failures"] == [] and got["sites"] == []
    assert "ground_truth" not in expected and expected["failures"]


def test_without_a_route_the_mission_lays_one_out_and_a_range_sensor_is_kept():
    from infer_bt.testing import ScriptedPolicy

    mission = load_mission("nf2_dead_end")
    sim = SimRobot(mission.world, seed=mission.seed, render=False)
    runner = MissionRunner(mission, policy=ScriptedPolicy("ok*10"), robot=PlainRobot(sim), realtime=False)
    assert runner.route is not sim.world.route and np.allclose(runner.route.pts, sim.world.route.pts)  # the spec's

    class Ranged(PlainRobot):
        def ranges(self):
            return RangeScan(np.zeros(1), np.ones(1))

    sim = SimRobot(mission.world)
    assert type(observed(PlainRobot(sim))) is ObservedRobot
    ranged = observed(Ranged(sim))
    assert isinstance(ranged, ObservedRangeRobot) and ranged.ranges().ranges[0] == 1.0


def test_the_view_keeps_time_ticks_and_distance_from_what_the_robot_reports():
    sim = SimRobot(load_mission("nf2_dead_end").world, render=False)
    view = observed(PlainRobot(sim))
    for _ in range(10):
        view.observe()
        view.command(1.0, 0.0)
    view.observe()
    assert view.ticks == 10 and view.t == pytest.approx(sim.t)
    assert view.distance_m == pytest.approx(np.hypot(*(sim.state.pose[:2] - sim.world.route.pose_at(0.0)[:2])), abs=1e-6)


def test_the_rate_keeper_holds_the_period_and_counts_overruns():
    from infer_bt.mission.realtime import RateKeeper

    now = [0.0]
    slept = []
    rate = RateKeeper(0.1, clock=lambda: now[0], sleep=lambda s: (slept.append(round(s, 6)), now.__setitem__(0, now[0] + s)))
    for work in (0.02, 0.05, 0.25, 0.01):  # the third tick overruns its period
        rate.wait()
        now[0] += work
    rate.wait()
    assert rate.overruns == 1 and rate.ticks == 5
    assert slept == [0.08, 0.05, 0.09] and rate.summary()["worst_tick_ms"] == 250.0


class SilentCamera(PlainRobot):
    """A robot whose left camera stops after 2 s of its own time."""

    def sensor_ages(self):
        t = self._sim.t
        return {"camera /cam_left": max(0.0, t - 2.0), "odometry /odom": 0.0}


def test_a_silent_sensor_stops_the_run_naming_it(tmp_path):
    from infer_bt.testing import ScriptedPolicy

    mission = load_mission("nf2_dead_end").model_copy(update={"failures": []})
    sim = SimRobot(mission.world, seed=mission.seed, render=False)
    robot = SilentCamera(sim)
    rec = MissionRunner(mission, policy=ScriptedPolicy("ok*400"), robot=robot, route=sim.world.route,
                        realtime=False).run()
    assert rec.outcome == "help_requested" and rec.reason == "camera /cam_left silent for 0.6 s"
    assert robot.help == rec.reason and abs(rec.sim_time_s - 2.6) < 0.15  # the sixth silent period stops it
    assert rec.realtime is None


def test_on_a_robot_the_run_is_held_to_the_control_rate():
    import time

    from infer_bt.testing import ScriptedPolicy

    mission = load_mission("nf2_dead_end").model_copy(update={"failures": []})
    mission.legs[0].time_budget_s = 1.0
    sim = SimRobot(mission.world, seed=mission.seed, render=False)
    start = time.monotonic()
    d = MissionRunner(mission, policy=ScriptedPolicy("ok*400"), robot=PlainRobot(sim), route=sim.world.route).run().as_dict()
    assert d["outcome"] == "timeout" and time.monotonic() - start >= 0.9
    assert d["realtime"]["ticks"] == d["ticks"] and d["realtime"]["overruns"] >= 0
