"""ActionBuffer: reverse order, negated velocities, consumption, and that replaying it retraces the path."""

import numpy as np
import pytest

from infer_bt.recovery.action_buffer import ActionBuffer
from infer_bt.sim.kinematics import integrate


def test_take_reverse_is_newest_first_negated_and_consumes():
    buf = ActionBuffer()
    for i in range(5):
        buf.push(0.1 * (i + 1), 0.01 * (i + 1))
    plan = buf.take_reverse(max_ticks=3)
    assert plan == [(-0.5, -0.05), (-0.4, -0.04), (-0.30000000000000004, -0.03)]
    assert len(buf) == 2
    assert buf.take_reverse() == [(-0.2, -0.02), (-0.1, -0.01)]  # a second backtrack goes further back
    assert len(buf) == 0 and buf.take_reverse() == []


def test_capacity_and_distance_limits():
    buf = ActionBuffer(capacity=4)
    for _ in range(10):
        buf.push(0.5, 0.0)
    assert len(buf) == 4 and buf.distance_m() == pytest.approx(0.2)
    plan = buf.take_reverse(max_distance_m=0.1)
    assert len(plan) == 2 and len(buf) == 2
    buf.push(float("nan"), 0.0)
    assert len(buf) == 2  # never records a command it could not replay
    with pytest.raises(ValueError):
        ActionBuffer(capacity=0)


def test_replaying_the_reversed_buffer_retraces_a_unicycle_path():
    rng = np.random.default_rng(0)
    pose = np.zeros(3)
    buf = ActionBuffer()
    for _ in range(40):
        v, w = rng.uniform(0.2, 0.8), rng.uniform(-1.0, 1.0)
        pose = integrate(pose, v, w, 0.1)
        buf.push(v, w)
    for v, w in buf.take_reverse():
        pose = integrate(pose, v, w, 0.1)
    np.testing.assert_allclose(pose, np.zeros(3), atol=1e-9)
