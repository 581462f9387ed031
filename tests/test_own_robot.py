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


def test_the_route_is_required_and_a_range_sensor_is_kept():
    mission = load_mission("nf2_dead_end")
    with pytest.raises(ValueError, match="route"):
        MissionRunner(mission, policy=object(), robot=PlainRobot(SimRobot(mission.world)))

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
