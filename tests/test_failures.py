"""Each failure injector's effect, and whether it is recoverable as intended."""

import numpy as np
import pytest

from infer_bt.sim.expert import Expert
from infer_bt.sim.reachability import reachable
from infer_bt.sim.robot import SimRobot
from infer_bt.sim.spec import FailureSpec
from infer_bt.sim.world import Kind

from .conftest import world_spec

KINDS = ("corridor", "plaza", "park")


def _drive_expert(robot, until_s=None, max_t=120.0, stop_if=None):
    expert = Expert(robot.world.route)
    actions = []
    while robot.collision is None and robot.t < max_t and (until_s is None or robot.s < until_s):
        if stop_if is not None and stop_if(robot):
            break
        robot.command(*expert.act(robot.pose, robot.pedestrian_states()))
        actions.append(robot.last_command)
    return actions


def test_sensor_failure_blacks_out_from_its_trigger_on():
    r = SimRobot(world_spec(), seed=0, failures=[FailureSpec(type="sensor_failure", t_s=1.0)])
    assert r.observe().images.max() > 0
    for _ in range(9):
        r.command(0.5, 0.0)
    assert r.observe().images.max() > 0  # t = 0.9 s
    r.command(0.5, 0.0)
    for _ in range(5):
        assert r.observe().images.max() == 0
        r.command(0.5, 0.0)
    assert [e.type for e in r.failures.events] == ["sensor_failure"]


def test_sensor_failure_of_one_camera():
    r = SimRobot(world_spec(), seed=0, failures=[FailureSpec(type="sensor_failure", t_s=0.0, cameras=[2])])
    img = r.observe().images
    assert img[2].max() == 0 and img[0].max() > 0 and img[1].max() > 0


@pytest.mark.parametrize("kind", KINDS)
def test_dead_end_barrier_spans_the_tube_and_leaves_no_way_on(kind):
    r = SimRobot(world_spec(kind), seed=2, failures=[FailureSpec(type="dead_end", at_m=12.0)], render=False)
    route = r.world.route
    barrier = r.world.seg_kind == int(Kind.BARRIER)
    assert barrier.sum() == 1
    span = np.linalg.norm(r.world.seg_a[barrier] - r.world.seg_b[barrier])
    assert span > 2 * route.half_width[route.index_at(12.0)]  # wider than the tube: overlaps its walls
    start, goal = route.pose_at(2.0)[:2], route.pose_at(28.0)[:2]
    assert not reachable(r.world, start, goal)
    assert reachable(SimRobot(world_spec(kind), seed=2, render=False).world, start, goal)  # control: no barrier
    _drive_expert(r, until_s=28.0)
    assert r.collision is not None and r.collision.kind == "barrier"  # the expert has no way through


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("side", ["left", "right"])
def test_local_minimum_blocks_the_centreline_but_backtrack_and_turn_get_round(kind, side):
    spec = world_spec(kind)
    fail = [FailureSpec(type="local_minimum", at_m=12.0, side=side)]
    # head-on, the path follower runs into the clutter
    r = SimRobot(spec, seed=1, failures=fail, render=False, pedestrians=False)
    _drive_expert(r, until_s=28.0)
    assert r.collision is not None and r.collision.kind == "failure_clutter"
    # scripted recovery: stop when close, replay the buffer in reverse, rotate away from the clutter, resume
    r = SimRobot(spec, seed=1, failures=fail, render=False, pedestrians=False)
    buffer = _drive_expert(r, stop_if=lambda rb: rb.world.clearance(rb.pose[:2]) < 0.6 and rb.s < 12.0)
    assert r.collision is None
    for v, w in reversed(buffer[-20:]):
        r.command(-v, -w)
    turn = -1.0 if side == "left" else 1.0
    for _ in range(10):
        r.command(0.0, turn * 0.8)
    _drive_expert(r, until_s=28.0)
    assert r.collision is None and r.s >= 28.0
    assert reachable(r.world, r.world.route.pose_at(2.0)[:2], r.world.route.pose_at(28.0)[:2])


def test_local_minimum_by_time_is_placed_ahead_of_the_robot():
    r = SimRobot(world_spec(), seed=0, failures=[FailureSpec(type="local_minimum", t_s=2.0, ahead_m=2.5, side="left")], render=False)
    assert not (r.world.seg_kind == int(Kind.FAILURE_CLUTTER)).any()
    for _ in range(20):
        r.command(0.6, 0.0)
    assert (r.world.seg_kind == int(Kind.FAILURE_CLUTTER)).any()
    site = r.world.sites[-1]
    assert site["at_m"] == pytest.approx(r.failures.events[0].at_m)
    assert site["at_m"] == pytest.approx(r.s + 2.5)  # placed 2.5 m ahead when t reached 2 s (now)


@pytest.mark.parametrize("side,camera", [("left", 0), ("right", 2)])
def test_dynamic_obstacle_distance_side_and_camera(side, camera):
    r = SimRobot(world_spec("park", peds=0.0, clutter=0.0), seed=4,
                 failures=[FailureSpec(type="dynamic_obstacle", t_s=0.5, side=side, bearing_deg=50.0)])
    for _ in range(5):
        r.command(0.0, 0.0)
    close = [p for p in r.crowd.visible if p.kind == "close"]
    assert len(close) == 1
    rel = close[0].pos - r.pose[:2]
    d = float(np.linalg.norm(rel))
    lateral = float(rel @ np.array([-np.sin(r.pose[2]), np.cos(r.pose[2])]))
    assert 0.5 <= d <= 1.5
    assert (lateral > 0) == (side == "left")
    img = r.observe().images
    others = [c for c in range(3) if c != camera]
    # the pedestrian fills much of its camera: its image changes far more than the other cameras' do
    base = SimRobot(world_spec("park", peds=0.0, clutter=0.0), seed=4)
    for _ in range(5):
        base.command(0.0, 0.0)
    diff = np.abs(img.astype(int) - base.observe().images.astype(int)).mean(axis=(1, 2, 3))
    assert diff[camera] > 5 * max(diff[others])
    # it lingers, then walks away out of the path and vanishes
    for _ in range(100):
        r.command(0.0, 0.0)
    assert not [p for p in r.crowd.visible if p.kind == "close"] and r.collision is None


def test_dynamic_obstacle_distance_is_seeded_in_range():
    ds = []
    for seed in range(12):
        r = SimRobot(world_spec("plaza", peds=0.0), seed=seed, failures=[FailureSpec(type="dynamic_obstacle", t_s=0.0)], render=False)
        p = [p for p in r.crowd.visible if p.kind == "close"][0]
        ds.append(np.linalg.norm(p.pos - r.pose[:2]))
    assert min(ds) >= 0.5 and max(ds) <= 1.5 and np.std(ds) > 0.1


def test_infeasible_goal_hook_flags_the_observation():
    r = SimRobot(world_spec(), failures=[FailureSpec(type="infeasible_goal", t_s=0.2)], render=False)
    assert r.observe().extras["goal_feasible"]
    r.command(0, 0), r.command(0, 0)
    assert not r.observe().extras["goal_feasible"]
