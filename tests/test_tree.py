"""Recovery branches of the shipped trees, ticked against scripted detections (the users' harness)."""

import dataclasses
import math

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from infer_bt.bt.services import GuardedRobot
from infer_bt.testing import RecordingRobot, ScriptedPolicy, TreeHarness

DRIVE = [(0.5, 0.3 * math.sin(i / 5)) for i in range(40)]  # 2 m of curvy driving


def driven_robot(commands=DRIVE):
    robot = RecordingRobot()
    for v, w in commands:
        robot.command(v, w)
    return robot


TURN = {"advance_m": 0.0, "turn_back": False, "pass_m": 0.0, "grace_m": 0.0}  # plain rotations (the shipped trees side-step)


def test_right_bin_ood_rotates_left_then_resumes(tree_harness):
    h = tree_harness("infer", "ok*10, ood:R*3, ok*40", params=TURN)
    h.run(60)
    assert h.macro_actions == ["rotate_left"]
    assert [e[1] for e in h.events] == ["ood_detected", "recovery_action", "recovered"]
    turned = h.robot.pose[2]
    assert math.radians(40) < turned < math.radians(50)
    i = h.active.index("RotateLeft")
    assert i == 12  # detected on the 3rd OOD tick (debounce n=3), acting that same tick
    assert h.active[-1] == "FollowPolicy" and h.value("/recovering") is False
    assert h.policy.resets == 1  # recovery ended: policy state and band index reset


def test_left_bin_ood_rotates_right(tree_harness):
    h = tree_harness("infer", "ok*10, ood:L*3, ok*40", params=TURN).run(60)
    assert h.macro_actions == ["rotate_right"]
    assert -math.radians(50) < h.robot.pose[2] < -math.radians(40)


def test_sidestep_turns_advances_turns_back_and_is_cached_for_backtracking(tree_harness):
    h = tree_harness("infer", "ok*10, ood:R*3, ok*200", params={"advance_m": 1.2})
    h.run(160)
    assert h.macro_actions == ["rotate_left"] and h.events[-1][1] == "recovered"
    x0 = 12 * 0.05  # where it stood when it started the sidestep (12 policy ticks at 0.05 m)
    i = h.active.index("ResumeNavigation")
    pose = driven_robot(h.robot.commands[: i]).pose
    assert abs(pose[2]) < math.radians(3)  # heading restored
    assert abs(pose[1] - 1.2 * math.sin(math.radians(45))) < 0.05 and pose[0] > x0  # stepped left by ~0.85 m
    assert len(h.value("/action_buffer")) == len(h.robot.commands)  # every command sent, the sidestep's too


def test_sidestep_pass_carries_the_robot_on_along_the_original_heading(tree_harness):
    params = {"advance_m": 1.2}
    plain = tree_harness("infer", "ok*10, ood:R*3, ok*200", params={**params, "pass_m": 0.0}).run(150)
    passed = tree_harness("infer", "ok*10, ood:R*3, ok*200", params={**params, "pass_m": 1.0}).run(150)

    def at_resume(h):
        return driven_robot(h.robot.commands[: h.active.index("ResumeNavigation")]).pose

    a, b = at_resume(plain), at_resume(passed)
    assert abs(b[2]) < math.radians(3) and abs(b[1] - a[1]) < 0.02  # same heading and lateral step ...
    assert b[0] - a[0] == pytest.approx(1.0, abs=0.03)  # ... then 1 m further along
    assert passed.macro_actions == ["rotate_left"] and passed.events[-1][1] == "recovered"
    with pytest.raises(ValueError, match="turn_back"):
        from infer_bt.bt.recovery_actions import RotateLeft
        RotateLeft("r", services=None, angle_deg=45, rate=1.0, advance_m=0.0, advance_speed=0.5, pass_m=1.0, turn_back=False)


def test_only_one_sidestep_per_episode_then_backtrack(tree_harness):
    h = tree_harness("infer", "ok*20, ood:R*300", prefill=DRIVE, params={"backtrack_m": 1.0})
    h.run(300)
    assert h.macro_actions[:3] == ["rotate_left", "backtrack", "backtrack"] and h.help_reason is not None


@pytest.mark.parametrize("bins", ["M", "LR", "LMR", ""])
def test_no_single_side_backtracks_along_the_reversed_negated_buffer(bins):
    robot = driven_robot()
    start = robot.pose.copy()
    script = f"ood{':' + bins if bins else ''}*3, ok*60"
    h = TreeHarness("infer", script, prefill=DRIVE, robot=robot, params={"backtrack_m": 1.0})
    h.run(40)
    assert h.macro_actions == ["backtrack"]
    sent = [c for c, a in zip(h.tick_commands, h.active) if a == "Backtrack" and c is not None]
    driven = DRIVE + [(0.5, 0.0)] * 2  # the policy drove two ticks before the third OOD tick
    expected = [(-v, -w) for v, w in reversed(driven[-20:])]  # 1 m at 0.5 m/s: exactly the last 20, undone
    assert np.allclose(sent, expected)
    after = driven_robot(h.robot.commands[: len(driven) + 20])  # up to the end of the backtrack
    before = driven_robot(driven[:-20])  # the robot retraced its path: back where it was 20 commands ago
    assert np.linalg.norm(after.pose[:2] - before.pose[:2]) < 0.02
    assert np.linalg.norm(after.pose[:2] - start[:2]) > 0.5


def test_attempts_exhausted_asks_for_help_with_a_reason(tree_harness):
    h = tree_harness("infer", "ok*5, ood:M*400", prefill=DRIVE * 3, params={"memory_radius_m": 0.0, "t_max_tries": 3, "backtrack_m": 0.5})
    h.run(300)
    assert h.macro_actions == ["backtrack"] * 3
    reason = h.help_reason
    assert reason is not None
    assert "3 recovery attempts (backtrack, backtrack, backtrack)" in reason
    assert "score 20.0 > bound 10.0" in reason and "OOD bins: middle" in reason and "since detection" in reason
    assert [e[1] for e in h.events][-1] == "get_help"
    assert h.statuses[-1] == Status.SUCCESS and h.active[-1] == "GetHelp"
    n = len(h.robot.commands)
    h.tick(5)  # after asking, the robot is held still
    assert len(h.robot.commands) == n and len(h.robot.help_reasons) == 1


def test_a_view_ood_everywhere_and_unchanged_after_a_backtrack_asks_for_help_at_once(tree_harness):
    h = tree_harness("infer", "ok*5, ood:LMR*400", prefill=DRIVE, params={"memory_radius_m": 0.0, "t_max_tries": 3, "backtrack_m": 0.5})
    h.run(60)
    assert h.macro_actions == ["backtrack"]  # one attempt, not three: what moved with the robot is not the scene
    assert "1 recovery attempt (backtrack)" in h.help_reason and "moves with the robot" in h.help_reason
    # the same detection, localised to the middle after the backtrack: the next attempts are made
    moved = tree_harness("infer", "ok*5, ood:LMR*10, ood:M*400", prefill=DRIVE,
                         params={"memory_radius_m": 0.0, "t_max_tries": 3, "backtrack_m": 0.5}).run(300)
    assert moved.macro_actions == ["backtrack"] * 3 and "moves with the robot" not in moved.help_reason
    # OOD everywhere but changing as the robot moves (a corner, clutter all round): every attempt is made
    class Changing(ScriptedPolicy):
        def step(self, obs):
            p = super().step(obs)
            return dataclasses.replace(p, score=p.score * (1 + 0.01 * self.i), bin_scores=p.bin_scores * (1 + 0.01 * self.i))

    changing = tree_harness("infer", Changing("ok*5, ood:LMR*400"), prefill=DRIVE,
                            params={"memory_radius_m": 0.0, "t_max_tries": 3, "backtrack_m": 0.5}).run(300)
    assert changing.macro_actions == ["backtrack"] * 3 and "moves with the robot" not in changing.help_reason
    # the blind tree ignores the heatmap, so it makes all its attempts
    blind = tree_harness("infer_blind", "ok*5, ood:LMR*400", prefill=DRIVE, params={"t_max_tries": 3}).run(400)
    assert len(blind.macro_actions) == 3 and blind.help_reason is not None


def test_backtrack_is_timed_for_the_platforms_reversing_limit(tree_harness):
    robot = driven_robot()
    h = tree_harness("infer", "ood*3, ok*60", prefill=DRIVE, robot=robot, params={"backtrack_m": 1.0,
                                                                                "backtrack_speed": 0.8})
    h.run(40)
    sent = [c for c, a in zip(h.tick_commands, h.active) if a == "Backtrack" and c is not None]
    assert min(v for v, _ in sent) >= robot.limits.v_min - 1e-9  # never asked for more than it can do ...
    after = driven_robot(h.robot.commands[: len(DRIVE) + 2 + len(sent)])
    before = driven_robot((DRIVE + [(0.5, 0.0)] * 2)[:-20])
    assert np.linalg.norm(after.pose[:2] - before.pose[:2]) < 0.02  # ... so the full metre is retraced


def test_attempt_count_resets_only_after_real_progress():
    script = "ok*20, ood:R*3, ok*30, ood:R*3, ok*80"
    # the count alone (memory off: with it, trouble back on the right after a left turn turns left again)
    quick = TreeHarness("infer", script, params={"reset_after_m": 3.0, "memory_radius_m": 0.0, **TURN}).run(90)
    assert quick.macro_actions == ["rotate_left", "backtrack"]  # one sidestep/turn per episode, then retreat
    assert quick.value("/attempts") == 1  # the first recovery did not hold: ~1.5 m driven before re-detection
    paper = TreeHarness("infer", script, params={"reset_after_m": 0.0, **TURN}).run(90)
    assert paper.value("/attempts") == 0  # the paper's rule: detection cleared, so the count reset
    assert paper.macro_actions == ["rotate_left", "rotate_left"]
    # with t_max_tries 2, two short-lived recoveries are enough to ask for help
    give_up = TreeHarness("infer", "ok*20" + ", ood:M*3, ok*40" * 4, prefill=DRIVE,
                          params={"memory_radius_m": 0.0, "t_max_tries": 2}).run(300)
    assert give_up.help_reason is not None and give_up.macro_actions == ["backtrack", "backtrack"]


def test_debounce_needs_n_consecutive_ticks(tree_harness):
    h = tree_harness("infer", "ok*5, ood:R*2, ok*3, ood:R, ok*10").run(30)
    assert h.macro_actions == [] and not any(e[1] == "ood_detected" for e in h.events)
    h = tree_harness("infer", "ok*5, ood:R*2, ok*10", params={"n_consecutive": 2, **TURN}).run(30)
    assert h.macro_actions == ["rotate_left"]


def test_blind_tree_choice_is_seeded_and_ignores_the_bins():
    def picks(seed):
        return TreeHarness("infer_blind", "ok*5" + ", ood:R*3, ok*40" * 4, prefill=DRIVE, seed=seed,
                           params={"reset_after_m": 0.0, **TURN}).run(250).macro_actions
    assert picks(3) == picks(3)
    seen = {a for s in range(6) for a in picks(s)}
    assert seen == {"rotate_left", "rotate_right", "backtrack"}


def test_il_only_ignores_detections(tree_harness):
    h = tree_harness("il_only", "ood:R*50").run(50)
    assert h.events == [] and h.help_reason is None
    assert h.robot.commands == [(0.5, 0.0)] * 50
    assert set(h.active) == {"FollowPolicy"}


def test_leg_goal_ends_the_tick_with_success():
    h = TreeHarness("infer", "ok*50", goal=(1.0, 0.0, 0.0)).run(30)
    first = h.statuses.index(Status.SUCCESS)
    assert h.active[first] == "LegReached" and h.value("/leg_reached") is True
    assert 0 <= first <= 2  # 0.05 m per tick: within the 1 m radius from the start


class _BrokenPolicy(ScriptedPolicy):
    def step(self, obs):
        p = super().step(obs)
        if self.i > 5:
            return type(p)(p.action, p.kl, float("nan"), p.bound, False, p.heatmap, p.bin_scores, p.bin_ood, None, p.t_index)
        return p


def test_a_non_finite_score_stops_the_robot_and_fails_the_tree():
    h = TreeHarness("infer", _BrokenPolicy("ok*20"))
    h.run(10, until_help=False)
    assert h.statuses[:5] == [Status.RUNNING] * 5 and h.statuses[5] == Status.FAILURE
    assert "non-finite policy output" in h.services.fault
    assert h.robot.stops >= 1 and all(np.isfinite(h.robot.commands).all(axis=1))


def test_guarded_robot_clamps_refuses_non_finite_and_sends_one_command_per_tick():
    robot = RecordingRobot()
    g = GuardedRobot(robot)
    g.new_tick()
    g.command(5.0, -9.0)
    g.command(0.1, 0.1)  # second in the same tick: dropped
    g.new_tick()
    g.command(float("nan"), 0.0)
    assert robot.commands == [(1.0, -1.5)] and robot.stops == 1 and g.dropped == 1 and g.refused == 1


def test_yaml_and_exported_xml_build_the_same_tree(tmp_path):
    from infer_bt.bt.loader import check_tree, to_xml
    from infer_bt.bt.tree_source import find_tree, read_tree

    xml = tmp_path / "infer.xml"
    xml.write_text(to_xml(check_tree(read_tree(find_tree("infer")))))
    script = "ok*10, ood:R*3, ok*200, ood:M*3, ok*40"
    a = TreeHarness("infer", script, prefill=DRIVE).run(280)
    b = TreeHarness(xml, script, prefill=DRIVE).run(280)
    assert [(n.name, type(n).__name__) for n in a.root.iterate()] == [(n.name, type(n).__name__) for n in b.root.iterate()]
    assert a.macro_actions == b.macro_actions == ["rotate_left", "backtrack"]
    assert a.robot.commands == b.robot.commands


def test_remapped_ports_wire_to_other_keys(tmp_path):
    tree = tmp_path / "t.yaml"
    tree.write_text("root:\n  Sequence:\n    memory: false\n    children:\n"
                    "      - Perceive: {window: 3, detection_bins: '{bins_seen}'}\n"
                    "      - BinOOD: {bin: right, detection_bins: '{bins_seen}'}\n")
    h = TreeHarness(tree, "ood:R*3, ok*3").run(6)
    assert py_trees.blackboard.Blackboard.get("/bins_seen") == (False, False, False)
    assert h.statuses[0] == Status.SUCCESS  # the first OOD tick's majority already says right
    assert not py_trees.blackboard.Blackboard.exists("/detection_bins")


def test_beside_only_trouble_is_passed_during_the_grace_but_ahead_is_not(tree_harness):
    side = tree_harness("infer", "ok*10, ood:R*3, ok*20, ood:R*6, ok*40", params={**TURN, "grace_m": 1.5}).run(70)
    assert side.macro_actions == ["rotate_left"]  # the second right-only OOD came inside the grace
    ahead = tree_harness("infer", "ok*10, ood:R*3, ok*20, ood:M*6, ok*40", prefill=DRIVE,
                         params={**TURN, "grace_m": 1.5, "memory_radius_m": 0.0}).run(70)
    assert ahead.macro_actions == ["rotate_left", "backtrack"]
    # with the memory on, the left sidestep tried here gives way to the other side, whose turn and creep need a
    # heading known to be clear; the harness robot has no range scan, so the backtrack follows in the same attempt
    remembered = tree_harness("infer", "ok*10, ood:R*3, ok*20, ood:M*6, ok*40", prefill=DRIVE,
                              params={**TURN, "grace_m": 1.5}).run(70)
    assert remembered.macro_actions == ["rotate_left", "backtrack"]
    assert "no range scan" in remembered.node("RightClearToCreep").feedback_message


def test_retime_keeps_the_path_within_the_reversing_limit():
    from infer_bt.recovery.motion import retime
    from infer_bt.sim.kinematics import integrate

    rng = np.random.default_rng(0)
    plan = [(float(-rng.uniform(0.3, 1.0)), float(rng.uniform(-1, 1))) for _ in range(30)] + [(0.0, 0.5)] * 3
    slow = retime(plan, 0.5)
    assert max(abs(v) for v, _ in slow) <= 0.5 + 1e-9 and len(slow) > len(plan)
    a = b = np.zeros(3)
    for v, w in plan:
        a = integrate(a, v, w, 0.1)
    for v, w in slow:
        b = integrate(b, v, w, 0.1)
    assert np.linalg.norm(a[:2] - b[:2]) < 2e-3 and abs(a[2] - b[2]) < 1e-9  # same end pose (blended arcs: < 2 mm)


def test_the_readme_example_passes_through_the_installed_pytest_plugin(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    start = readme.index("```python\ndef test_trouble_on_the_right_turns_left") + len("```python\n")
    block = readme[start : readme.index("```", start)]
    (tmp_path / "test_user.py").write_text(block)
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "test_user.py")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0 and f"{block.count('def test_')} passed" in r.stdout, r.stdout + r.stderr


def test_false_detections_are_counted_before_the_failure_only():
    from infer_bt.evaluation.scenarios import nominal_flags, score_run

    ood = [False, True, True, True, False] + [True] * 4 + [False] * 3 + [True] * 5
    run = {"failures": [{"type": "dead_end", "t_s": 1.5}], "events": [{"t_s": 1.6, "kind": "ood_detected"}],
           "outcome": "help_requested", "help_s": 3.0,
           "track": {"t_s": [round(0.1 * (i + 1), 2) for i in range(len(ood))], "ood": ood}}
    assert nominal_flags(run) == [0.4, 0.8]  # the third streak comes after the failure took effect
    s = score_run(run)
    assert s["detected"] and s["handled"] and s["time_s"] == 1.4 and s["false_detections"] == 2
    assert nominal_flags(run, n=4) == [0.9]  # debounced as the mission does: only the 4-tick streak counts
    assert score_run(run, n=4)["false_detections"] == 1


def test_seeing_placed_clutter_before_reaching_it_counts_as_detection():
    from infer_bt.evaluation.scenarios import score_run

    ts = [round(0.1 * (i + 1), 2) for i in range(60)]
    poses = [[0.1 * i, 0.0, 0.0] for i in range(60)]  # 1 m/s along x; clutter at x = 6, failure "takes effect" at 5 s
    run = {"failures": [{"type": "local_minimum", "t_s": 5.0}], "sites": [{"type": "local_minimum", "xy": [6.0, 0.0]}],
           "events": [{"t_s": 1.5, "kind": "ood_detected"}, {"t_s": 4.0, "kind": "ood_detected"},
                      {"t_s": 5.5, "kind": "recovered"}],
           "outcome": "completed", "help_s": None, "track": {"t_s": ts, "ood": [False] * 60, "pose": poses}}
    s = score_run(run)  # the first detection, at 1.5 s, was 4.6 m from the clutter: within clear_m (6 m)
    assert s["detected"] and s["handled"] and s["time_s"] == 4.0
    run["track"]["pose"] = [[0.1 * i - 5.0, 0.0, 0.0] for i in range(60)]  # the same run 5 m further back:
    assert not score_run(run)["detected"]  # 9.6 m and 7.1 m away, before the failure took effect: not this failure


def test_policy_leaf_slows_while_ticks_are_above_the_band_before_detection(tree_harness):
    # two onset ticks stay under the debounce (n = 3): no recovery, but the policy leaf caps the speed meanwhile
    h = tree_harness("infer", "ok*5, jump:R*2, ok*5", params=TURN).run(12)
    assert h.events == [] and h.active == ["FollowPolicy"] * 12
    assert [v for v, _ in h.robot.commands] == pytest.approx([0.5] * 5 + [0.25] * 2 + [0.5] * 5)
    free = tree_harness("infer", "ok*5, jump:R*2, ok*5", params={**TURN, "caution_v": 1.0}).run(12)
    assert [v for v, _ in free.robot.commands] == pytest.approx([0.5] * 12)
    creeping = tree_harness("infer", "ok*5, ood:R*2, ok*5", params=TURN).run(12)  # above the band, no onset
    assert [v for v, _ in creeping.robot.commands] == pytest.approx([0.5] * 12)


def test_sudden_onset_beside_is_waited_out_without_turning(tree_harness):
    h = tree_harness("infer", "ok*10, jump:R*6, ok*30", params=TURN).run(45)
    assert h.macro_actions == ["wait"]
    assert [e[1] for e in h.events] == ["ood_detected", "recovery_action", "recovered"]
    assert "a sudden onset" in h.events[0][2]
    waited = [c for c, a in zip(h.tick_commands, h.active) if a == "Wait"]
    assert len(waited) >= 3 and all(c is None or c == (0.0, 0.0) for c in waited)  # held still
    assert abs(h.robot.pose[2]) < 1e-9 and h.active[-1] == "FollowPolicy" and h.policy.resets == 1


def test_an_onset_that_stays_is_waited_for_max_s_then_side_stepped(tree_harness):
    h = tree_harness("infer", "ok*10, jump:R*400", params={**TURN, "wait_s": 1.0}).run(80)
    assert h.macro_actions[:2] == ["wait", "rotate_left"]
    assert h.active.count("Wait") == 10  # 1 s of waiting; on the next tick it gives up ...
    i = h.active.index("RotateLeft")
    assert h.active[i - 10 : i] == ["Wait"] * 10  # ... and the same attempt side-steps in that tick


@pytest.mark.parametrize("script, first", [("ok*10, ood:R*3, ok*40", "rotate_left"),  # above the band: static
                                           ("ok*10, jump*4, ok*40", "backtrack"),  # sudden but nothing localised
                                           ("ok*10, jump:LR*4, ok*40", "backtrack"),  # both sides
                                           ("ok*10, jump:M*4, ok*40", "backtrack")])  # ahead, not beside
def test_only_a_sudden_onset_beside_the_robot_is_waited_for(tree_harness, script, first):
    h = tree_harness("infer", script, params=TURN).run(60)
    assert h.macro_actions[0] == first


def test_the_tree_and_its_harness_load_without_torch():
    # trees, missions and the harness are validated and unit-tested without the model's stack (validate: 0.8 s)
    import subprocess
    import sys

    code = ("import sys, infer_bt.bt.loader, infer_bt.testing, infer_bt.mission.schema; "
            "sys.exit(int('torch' in sys.modules or 'numba' in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_a_robot_strayed_from_the_route_steers_back_only_when_asked():
    # the path runs along y = 3; the robot starts at the origin facing +x, 3 m right of it, the policy driving straight
    path = [(-5.0, 3.0), (100.0, 3.0)]
    off = TreeHarness("infer", "ok*40", leg_path=path).run(30)
    assert all(abs(c[1]) < 1e-9 for c in off.tick_commands if c)  # 0 (the default): the policy's command as it is
    on = TreeHarness("infer", "ok*80", params={"return_off_m": 2.0}, leg_path=path).run(80)
    turns = [c[1] for c in on.tick_commands if c]
    assert turns[0] > 0.5 and all(c[0] <= 0.5 + 1e-9 for c in [c for c in on.tick_commands if c][:5])
    lateral = [abs(3.0 - p[1]) for p in on.poses]
    assert min(lateral) < 1.0  # steered back within half of 2 m ...
    assert abs(turns[-1]) < 1e-9  # ... and then the policy drives on as it would
