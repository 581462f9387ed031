"""Trees as a Groot2 user writes them: BT.CPP's standard nodes with their semantics, parameters left out taking the
one declaration's defaults, and the palette Groot2 loads (`infer-bt nodes --groot`)."""

import math
import xml.etree.ElementTree as ET

import py_trees
import pytest
from py_trees.common import Status

from infer_bt.bt.btcpp_nodes import Delay, ForceFailure, ForceSuccess, KeepRunningUntilFailure, Repeat, RetryUntilSuccessful, Sleep, Timeout
from infer_bt.mission.runner import MissionRunner
from infer_bt.mission.schema import load_mission
from infer_bt.testing import ScriptedPolicy
from tests.test_parameters import MISSION  # a straight corridor; {tree}, {extra}

GROOT_TREE = """<?xml version="1.0" encoding="UTF-8"?>
<root BTCPP_format="4" main_tree_to_execute="Main">
  <BehaviorTree ID="Main">
    <ReactiveSequence name="Tick">
      <Perceive/>
      <ReactiveFallback name="Mission">
        <LegReached/>
        <ReactiveSequence name="Navigate">
          <InDistribution/>
          <FollowPolicy/>
        </ReactiveSequence>
        <ReactiveFallback name="Recover">
          <RetryUntilSuccessful num_attempts="3">
            <Sequence name="Attempt">
              <Fallback name="Choose">
                <Sequence name="AwayFromRight">
                  <BinOOD bin="right"/>
                  <RotateLeft/>
                </Sequence>
                <Backtrack/>
              </Fallback>
              <Delay delay_msec="200">
                <AlwaysSuccess/>
              </Delay>
              <Recheck/>
              <ResumeNavigation/>
            </Sequence>
          </RetryUntilSuccessful>
          <ForceFailure>
            <AlwaysSuccess/>
          </ForceFailure>
          <GetHelp/>
        </ReactiveFallback>
      </ReactiveFallback>
    </ReactiveSequence>
  </BehaviorTree>
  <TreeNodesModel>
    <Action ID="RotateLeft"/>
  </TreeNodesModel>
</root>
"""



def test_a_groot_tree_with_standard_nodes_and_left_out_parameters_validates_and_runs(tmp_path, run_cli):
    tree = tmp_path / "groot.xml"
    tree.write_text(GROOT_TREE)
    mission = tmp_path / "m.yaml"
    mission.write_text(MISSION.format(tree=tree, extra="recovery: {rotate_deg: 30}\n"))
    code, out, err = run_cli("validate", tree, mission)
    assert code == 0, err
    rec = MissionRunner(load_mission(mission), policy=ScriptedPolicy("ok*20, ood:R*3, ok*400"), render=False).run()
    assert rec.outcome == "completed"
    assert [e["detail"] for e in rec.events if e["kind"] == "recovery_action"] == ["rotate_left"]
    # <RotateLeft/> turned by the mission's rotate_deg (every tunable is exposed in XML) ...
    assert abs(math.degrees(max(abs(p[2]) for p in rec.track["pose"])) - 30.0) < 3.0
    mission.write_text(MISSION.format(tree=tree, extra=""))
    rec = MissionRunner(load_mission(mission), policy=ScriptedPolicy("ok*20, ood:R*3, ok*400"), render=False).run()
    assert abs(math.degrees(max(abs(p[2]) for p in rec.track["pose"])) - 45.0) < 3.0  # ... else the declared 45


def test_a_left_out_parameter_without_a_declaration_is_still_required(tmp_path, run_cli):
    tree = tmp_path / "t.xml"
    tree.write_text('<root BTCPP_format="4"><BehaviorTree ID="M"><Sequence><Perceive/><BinOOD/></Sequence>'
                    "</BehaviorTree></root>")
    code, _, err = run_cli("validate", tree)
    assert code == 2 and "BinOOD.bin: required parameter of BinOOD is missing" in err


class Clock:
    now = 0.0


def ticks(node, times, clock):
    out = []
    for t in times:
        clock.now = t
        node.tick_once()
        out.append(node.status)
    return out


def test_btcpp_decorators_keep_btcpp_semantics_on_the_robots_clock():
    c = Clock()
    S, F, R = Status.SUCCESS, Status.FAILURE, Status.RUNNING
    failing = RetryUntilSuccessful("r", py_trees.behaviours.Failure("f"), c, num_attempts=3)
    assert ticks(failing, [0, 0.1, 0.2], c) == [R, R, F]
    assert ticks(Repeat("p", py_trees.behaviours.Success("s"), c, num_cycles=2), [0, 0.1], c) == [R, S]
    assert ticks(Repeat("p", py_trees.behaviours.Failure("f"), c, num_cycles=5), [0], c) == [F]
    assert ticks(KeepRunningUntilFailure("k", py_trees.behaviours.Success("s"), c), [0, 0.1], c) == [R, R]
    assert ticks(ForceFailure("x", py_trees.behaviours.Success("s"), c), [0], c) == [F]
    assert ticks(ForceFailure("x", py_trees.behaviours.Running("r"), c), [0], c) == [R]
    assert ticks(ForceSuccess("x", py_trees.behaviours.Failure("f"), c), [0], c) == [S]
    assert ticks(Delay("d", py_trees.behaviours.Success("s"), c, delay_msec=500), [0, 0.2, 0.4, 0.5], c) == [R, R, R, S]
    assert ticks(Timeout("t", py_trees.behaviours.Running("r"), c, msec=300), [0, 0.1, 0.2, 0.3], c) == [R, R, R, F]
    with pytest.raises(ValueError, match="num_attempts"):
        RetryUntilSuccessful("r", py_trees.behaviours.Failure("f"), c, num_attempts=0)


def test_sleep_holds_the_robot_for_its_time():
    held = []

    class Services:
        now = 0.0
        robot = type("R", (), {"hold": lambda self: held.append(1)})()

    s = Services()
    node = Sleep("s", s, msec=300)
    assert ticks(node, [0, 0.1, 0.2, 0.3], s) == [Status.RUNNING] * 3 + [Status.SUCCESS] and len(held) == 3


def test_the_groot_palette_lists_the_project_nodes_with_their_defaults(run_cli):
    code, out, _ = run_cli("nodes", "--groot")
    assert code == 0
    model = ET.fromstring(out).find("TreeNodesModel")
    by_id = {el.get("ID"): el for el in model}
    assert by_id["RotateLeft"].tag == "Action" and by_id["BinOOD"].tag == "Condition"
    assert by_id["RecoveryRetry"].tag == "Decorator" and by_id["RandomChoice"].tag == "Control"
    ports = {p.get("name"): p for p in by_id["RotateLeft"]}
    assert ports["angle_deg"].get("default") == "45.0" and "$rotate_deg" in ports["angle_deg"].text
    assert ports["pose"].tag == "input_port" and ports["pose"].get("default") == "{pose}"
    assert "RetryUntilSuccessful" not in by_id and "Sequence" not in by_id  # Groot2 ships those
