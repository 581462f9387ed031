"""The test doubles users build recovery tests on."""

import numpy as np
import pytest

from infer_bt.robot import Robot
from infer_bt.testing import RecordingRobot, ScriptedPolicy, ScriptedTick, parse_script


def test_parse_script_expands_repetitions_and_bins():
    ticks = parse_script("ok*2, ood:R*3, ood, ood:LM, ok")
    assert len(ticks) == 8
    assert ticks[:2] == [ScriptedTick(False)] * 2
    assert ticks[2] == ScriptedTick(True, (False, False, True))
    assert ticks[5] == ScriptedTick(True, (False, False, False))
    assert ticks[6] == ScriptedTick(True, (True, True, False))


@pytest.mark.parametrize("bad,item", [("ok, oops", 2), ("ood:X", 1), ("ok:L", 1), ("ood:LL", 1), ("ok*", 1)])
def test_parse_script_names_the_bad_item(bad, item):
    with pytest.raises(ValueError, match=f"script item {item} "):
        parse_script(bad)


def test_scripted_policy_plays_the_script_then_stays_nominal():
    policy = ScriptedPolicy("ok, ood:R, ood:L, ood:LR, ood")
    robot = RecordingRobot()
    got = [policy.step(robot.observe()) for _ in range(6)]
    assert [p.ood for p in got] == [False, True, True, True, True, False]
    assert [p.side for p in got] == [None, "right", "left", None, None, None]
    assert got[1].bin_ood.tolist() == [False, False, True] and got[1].score > got[1].bound
    hot = got[1].heatmap
    assert hot[:, 128:].mean() > hot[:, :64].mean()  # the heatmap is hot where the bins say
    assert [p.t_index for p in got] == list(range(6))
    policy.reset()
    assert policy.step(robot.observe()).t_index == 0 and policy.resets == 1


def test_recording_robot_records_and_clamps():
    robot = RecordingRobot()
    assert isinstance(robot, Robot)
    robot.command(5.0, 0.0)
    robot.command(-0.2, 0.5)
    robot.request_help("blocked ahead")
    assert robot.commands == [(1.0, 0.0), (-0.2, 0.5)]
    assert robot.stops == 1 and robot.help_reasons == ["blocked ahead"]
    assert robot.pose[0] == pytest.approx(0.1 - 0.02, abs=1e-3) and robot.t == pytest.approx(0.3)
    assert np.isfinite(robot.pose).all()
