"""The expert demonstrator: drives everything without collision and reacts to pedestrians at a distance."""

import numpy as np
import pytest

from infer_bt.mission.schema import builtin_mission
from infer_bt.sim.expert import DartNoise, Expert
from infer_bt.sim.pedestrians import NOMINAL_CLEARANCE_M, Pedestrian
from infer_bt.sim.robot import SimRobot

from .conftest import world_spec


def _drive(robot, dart_seed=None, max_t=900.0):
    expert = Expert(robot.world.route)
    noise = DartNoise(np.random.default_rng(dart_seed)) if dart_seed is not None else None
    end = robot.world.route.length - 0.5
    while robot.s < end and robot.t < max_t and robot.collision is None:
        a = expert.act(robot.pose, robot.pedestrian_states())
        robot.command(*(noise(a) if noise else a))
    return robot


@pytest.mark.parametrize("kind", ["corridor", "plaza", "park"])
def test_expert_drives_each_segment_kind_with_dart_noise(kind):
    for seed in range(10):
        r = _drive(SimRobot(world_spec(kind, 60, peds=15.0), seed=seed, render=False), dart_seed=seed)
        assert r.collision is None, f"seed {seed}: {r.collision}"
        assert r.s >= r.world.route.length - 0.5
        assert r.nominal_clearance_m >= NOMINAL_CLEARANCE_M


def test_expert_drives_the_300m_campus_route_for_10_seeds():
    spec = builtin_mission("campus").world
    for seed in range(10):
        r = _drive(SimRobot(spec, seed=seed, render=False), dart_seed=100 + seed)
        assert r.collision is None, f"seed {seed}: {r.collision}"
        assert r.s >= 299.0 and r.distance_m > 295.0
        assert r.nominal_clearance_m >= NOMINAL_CLEARANCE_M


def test_expert_slows_in_proportion_and_waits_for_a_pedestrian_ahead():
    r = SimRobot(world_spec("park", peds=0.0, clutter=0.0), seed=0, render=False, pedestrians=False)
    ex = Expert(r.world.route)
    pose = r.world.route.pose_at(5.0)
    fwd = np.array([np.cos(pose[2]), np.sin(pose[2])])
    speeds = []
    for d in (8.0, 3.8, 3.0, 2.2):
        ex.reset()
        speeds.append(ex.act(pose, [(pose[:2] + d * fwd, np.zeros(2))])[0])
    assert speeds[0] == pytest.approx(ex.act(pose, [])[0])  # far away: no reaction
    assert speeds[0] > speeds[1] > speeds[2] > speeds[3] == 0.0  # slows with proximity, stops close


def test_expert_waits_for_a_crossing_pedestrian_and_then_goes_on():
    r = SimRobot(world_spec("plaza", peds=0.0, clutter=0.0), seed=0, render=False, pedestrians=False)
    route = r.world.route
    start, end = route.pose_at(5.5, 5.0)[:2], route.pose_at(5.5, -5.0)[:2]
    r.crowd.add(Pedestrian("crossing", start, [end], 0.8, np.zeros((3, 3), np.float32), trigger_s=-1.0))
    expert = Expert(route)
    min_v_while_crossing, clearance = np.inf, np.inf
    for _ in range(300):
        r.command(*expert.act(r.pose, r.pedestrian_states()))
        ped = r.crowd.pedestrians[0]
        if not ped.done:
            clearance = min(clearance, np.linalg.norm(ped.pos - r.pose[:2]))
            lat = route.project(ped.pos)[2]
            if abs(lat) < 1.0:
                min_v_while_crossing = min(min_v_while_crossing, r.state.v)
    assert min_v_while_crossing < 0.1  # waited while it was on the path
    assert clearance >= NOMINAL_CLEARANCE_M and r.s > 15.0 and r.collision is None  # then went on


def test_expert_swerves_away_from_a_pedestrian_beside_the_path():
    r = SimRobot(world_spec("park", peds=0.0, clutter=0.0), seed=0, render=False, pedestrians=False)
    ex = Expert(r.world.route)
    pose = r.world.route.pose_at(5.0)
    ped = r.world.route.pose_at(9.0, 2.8)[:2]  # ahead, on the left
    for _ in range(20):
        ex.act(pose, [(ped, np.zeros(2))])
    assert ex.offset < -0.1  # moves to the right within the path
