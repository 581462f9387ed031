"""Kinematics limits and collisions."""

import numpy as np

from infer_bt.robot import Robot
from infer_bt.sim.kinematics import Limits, UnicycleState, integrate, step_velocity
from infer_bt.sim.robot import SimRobot
from infer_bt.sim.world import ROBOT_RADIUS

from .conftest import world_spec


def test_sim_robot_implements_the_robot_protocol():
    assert isinstance(SimRobot(world_spec(), render=False), Robot)


def test_velocity_and_acceleration_limits():
    lim = Limits()
    st = UnicycleState(pose=np.zeros(3))
    v, w = step_velocity(st, 5.0, 9.0, 0.1, lim)
    assert v == lim.accel * 0.1 and w == lim.alpha * 0.1  # acceleration-limited
    for _ in range(50):
        st.v, st.omega = step_velocity(st, 5.0, -9.0, 0.1, lim)
    assert st.v == lim.v_max and st.omega == -lim.omega_max  # velocity-limited
    st.v, st.omega = step_velocity(st, -5.0, 0.0, 0.1, lim)
    assert st.v == lim.v_max - lim.accel * 0.1
    assert lim.clamp(float("nan"), float("inf")) == (0.0, 0.0)  # never a non-finite command


def test_unicycle_integration_is_exact_on_a_circle():
    pose = np.zeros(3)
    for _ in range(100):
        pose = integrate(pose, 0.5, 0.5, np.pi * 2 / 100 / 0.5)  # one full turn of radius 1
    np.testing.assert_allclose(pose, [0.0, 0.0, 0.0], atol=1e-9)


def test_sim_respects_limits_end_to_end():
    r = SimRobot(world_spec(peds=0.0), render=False, pedestrians=False)
    prev = r.pose.copy()
    for _ in range(5):
        r.command(10.0, 0.0)
        step = np.linalg.norm(r.pose[:2] - prev[:2])
        assert step <= r.state.v * 0.1 + 1e-9 and r.state.v <= r.limits.v_max
        prev = r.pose.copy()
    assert r.last_command == (1.0, 0.0)


def test_collision_stops_the_robot_and_latches():
    r = SimRobot(world_spec("corridor", peds=0.0, clutter=0.0), render=False, pedestrians=False)
    for _ in range(300):  # turn toward the left wall and drive into it
        r.command(0.8, 1.5 if abs(r.pose[2] - r.world.route.heading[r.idx]) < np.pi / 2 - 0.1 else 0.0)
        if r.collision:
            break
    assert r.collision is not None and r.collision.kind in ("wall", "door")
    stopped_at = r.pose.copy()
    assert r.world.clearance(stopped_at[:2]) >= ROBOT_RADIUS - 1e-9  # never passed through
    for _ in range(10):
        r.command(1.0, 0.0)
    np.testing.assert_array_equal(r.pose, stopped_at)
    assert r.state.v == 0.0 and r.observe().extras["collision"] == r.collision.kind


def test_stop_and_request_help():
    r = SimRobot(world_spec(), render=False, pedestrians=False)
    for _ in range(10):
        r.command(0.8, 0.0)
    r.request_help("blocked")
    assert r.state.v == 0.0 and r.help_reason == "blocked"


def test_skipping_substep_checks_on_open_ground_changes_no_collision(monkeypatch):
    def drive(check_every_substep: bool):
        r = SimRobot(world_spec("plaza", peds=1.0, clutter=1.0), seed=3, render=False)
        if check_every_substep:
            monkeypatch.setattr(r, "_clear_within", lambda xy, travel: False)
        track = []
        for i in range(400):  # weave across the path until something is hit
            r.command(1.0, 1.2 * np.sin(i / 7.0))
            track.append(r.pose.copy())
            if r.collision:
                break
        return np.array(track), r.collision

    fast, hit_fast = drive(False)
    every, hit_every = drive(True)
    assert hit_every is not None  # the drive does reach something, so the skip is exercised on the way there
    assert hit_fast == hit_every
    np.testing.assert_array_equal(fast, every)
