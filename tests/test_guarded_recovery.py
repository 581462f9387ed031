"""The guard on the tree's own motions, the memory of what was tried, and the filtered heatmap — each ticked against
scripted detections (and, for the guard, walls the test robot measures its free space against)."""

import math

import numpy as np
import py_trees
import pytest

from infer_bt.recovery.guard import blocking, nearest_in_path
from infer_bt.recovery.leg_path import LegPath
from infer_bt.recovery.memory import RecoveryMemory
from infer_bt.robot import RangeScan
from infer_bt.testing import RecordingRobot, ScriptedPolicy, TreeHarness, WalledRobot

DRIVE = [(0.5, 0.0)] * 120  # 6 m of straight driving behind the robot, for backtracks


def scan_of(ranges: dict[float, float], beams: int = 72) -> RangeScan:
    """A scan that is clear all round but for the given {bearing in degrees: range}."""
    b = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    r = np.full(beams, np.inf)
    for deg, dist in ranges.items():
        r[int(np.argmin(np.abs(np.remainder(b - math.radians(deg) + np.pi, 2 * np.pi) - np.pi)))] = dist
    return RangeScan(b, r, 0.0, "test")


def test_the_guard_reads_only_what_lies_in_the_swept_corridor():
    assert blocking(scan_of({0: 0.5}), 0.5, 0.6).distance_m == 0.5  # dead ahead, nearer than the clearance
    assert blocking(scan_of({0: 0.8}), 0.5, 0.6) is None  # ahead but farther
    assert blocking(scan_of({60: 0.5}), 0.5, 0.6) is None  # beside: 0.43 m off the robot's line, outside its body
    assert blocking(scan_of({180: 0.4}), 0.5, 0.6) is None  # behind does not block going forward ...
    assert blocking(scan_of({180: 0.4}), -0.3, 0.6).direction == "behind"  # ... but does block reversing
    assert blocking(scan_of({0: 0.5}), 0.5, 0.0) is None  # clearance 0: the guard is off
    assert blocking(scan_of({90: 0.2}), 0.0, 0.6).direction == "beside"  # in place, only contact counts
    assert blocking(scan_of({26: 0.4}), 0.5, 0.6) is None  # near but wide of the cone at the clearance: beside
    assert blocking(None, 0.5, 0.6) is None  # no scan: nothing to guard with
    d, bearing = nearest_in_path(scan_of({0: 2.0, 10: 1.0}))
    assert abs(d - math.cos(math.radians(10))) < 1e-6 and abs(math.degrees(bearing) - 10) < 3


def test_a_sidestep_toward_a_wall_at_a_known_distance_stops_short_of_it(tree_harness):
    # right-side trouble → the sidestep goes left, then passes along +x toward a wall 2.5 m ahead of the start
    robot = WalledRobot(walls=[((2.5, -5.0), (2.5, 5.0))])
    h = tree_harness("infer", "ok*5, ood:R*3, ok*200", prefill=DRIVE, robot=robot,
                     params={"guard_clearance_m": 0.6, "memory_radius_m": 0.0})
    h.run(150)
    blocked = [d for _, kind, d in h.events if kind == "blocked"]
    assert blocked and blocked[0].startswith("rotate_left blocked: obstacle") and "ahead" in blocked[0]
    i = h.active.index("RotateLeft")
    stop = next(j for j in range(i, len(h.active)) if h.active[j] != "RotateLeft")
    x_at_stop = h.poses[stop][0]
    assert 2.5 - 0.6 - 0.1 <= x_at_stop <= 2.5 - 0.6 + 1e-6  # stopped at the clearance (within one tick of travel)
    assert robot.distance_to_walls() > 0.22 + 0.2  # never came near touching it
    # the same run unguarded drives into (through) the wall
    blind = tree_harness("infer", "ok*5, ood:R*3, ok*200", prefill=DRIVE, robot=WalledRobot(walls=robot.walls),
                         params={"guard_clearance_m": 0.0, "memory_radius_m": 0.0}).run(150)
    assert not [e for e in blind.events if e[1] == "blocked"] and max(p[0] for p in blind.poses) > 2.5


def test_a_blocked_sidestep_gives_way_to_the_other_side(tree_harness):
    # right-side trouble that, once the robot turned left, sits ahead of it: the left sidestep's pass is blocked by
    # a wall on the left half; the memory says left was tried here, the right bin is clear, so it turns right and
    # creeps on (the right is open), instead of backtracking
    robot = WalledRobot(walls=[((2.0, 0.0), (2.0, 5.0))])
    h = tree_harness("infer", "ok*5, ood:R*4, ood:M*30, ok*200", prefill=DRIVE, robot=robot,
                     params={"guard_clearance_m": 0.6, "memory_radius_m": 3.0})
    h.run(200)
    assert h.macro_actions[:3] == ["rotate_left", "rotate_right", "creep"]
    assert any(kind == "blocked" and d.startswith("rotate_left") for _, kind, d in h.events)
    assert "backtrack" not in h.macro_actions and h.help_reason is None
    assert robot.distance_to_walls() > 0.22 + 0.2
    # without the memory, the tree goes straight to a backtrack after the blocked sidestep
    forgetful = tree_harness("infer", "ok*5, ood:R*4, ood:M*30, ok*200", prefill=DRIVE,
                             robot=WalledRobot(walls=robot.walls),
                             params={"guard_clearance_m": 0.6, "memory_radius_m": 0.0}).run(200)
    assert forgetful.macro_actions[:2] == ["rotate_left", "backtrack"]


def test_the_same_place_twice_leads_to_a_different_choice(tree_harness):
    script = "ok*5, ood:R*3, ok*30, ood:R*3, ok*60"
    params = {"max_sidesteps": 3, "reset_after_m": 50.0, "advance_m": 0.0, "pass_m": 0.0, "turn_back": False,
              "grace_m": 0.0}
    forgetful = tree_harness("infer", script, prefill=DRIVE, params={**params, "memory_radius_m": 0.0}).run(120)
    assert forgetful.macro_actions == ["rotate_left", "rotate_left"]  # the same sidestep again
    remembering = tree_harness("infer", script, prefill=DRIVE, params={**params, "memory_radius_m": 10.0}).run(120)
    # left got it going, and the trouble is back on the right alone: turn left again and creep on, not the same
    # sidestep; the harness robot has no range sensor, so the creep does not drive blind, and a backtrack follows
    assert remembering.macro_actions == ["rotate_left", "rotate_left", "creep", "backtrack"]


def test_trouble_back_on_the_side_stepped_from_turns_that_way_again_once(tree_harness):
    params = {"max_sidesteps": 3, "reset_after_m": 50.0, "advance_m": 0.0, "pass_m": 0.0, "turn_back": False,
              "grace_m": 0.0, "memory_radius_m": 10.0}
    robot = WalledRobot(walls=[((40.0, -20.0), (40.0, 20.0))])  # far off: the guard sees free space all round
    h = tree_harness("infer", "ok*5, ood:R*3, ok*30, ood:R*3, ok*30, ood:R*3, ok*80", prefill=DRIVE, robot=robot,
                     params=params).run(250)
    assert h.macro_actions == ["rotate_left", "rotate_left", "creep", "backtrack"]  # the third time: not left again
    assert h.help_reason is None
    assert math.degrees(h.poses[-1][2]) > 80  # two left turns of 45°, neither turned back
    kinds = [(k, d) for _, k, d in h.events]
    assert kinds.index(("recovery_action", "creep")) == kinds.index(("recovery_action", "rotate_left"), 2) + 1


def left_bend(sign: float = 1.0) -> list[tuple[float, float]]:
    """A leg path that runs 2 m along x, then bends 90° left (or right, ``sign=-1``) on a 3 m radius."""
    a = np.linspace(0.0, np.pi / 2, 12)
    return [(0.0, 0.0)] + [(2.0 + 3 * np.sin(t), sign * (3 - 3 * np.cos(t))) for t in a] + [(5.0, sign * 20.0)]


def test_a_sidestep_toward_where_the_route_bends_passes_along_the_bend(tree_harness):
    # trouble on the right alone, and the leg's path bends left ahead: the sidestep's turn back and pass follow the
    # path at the offset its advance reached, instead of the original heading (which points at the bend's outer wall)
    robot = WalledRobot(walls=[((40.0, -20.0), (40.0, 20.0))])  # far off: the guard sees free space all round
    script = "ok*5, ood:R*4, ood:R*10, ok*100"
    h = tree_harness("infer", script, prefill=DRIVE, robot=robot, leg_path=left_bend()).run(150)
    assert h.macro_actions[:1] == ["rotate_left"] and h.help_reason is None
    leg = LegPath.of(left_bend())
    passed = [i for i, a in enumerate(h.active) if a == "RotateLeft"][-1]
    s_end, lane = leg.locate(h.poses[passed])
    assert 0.5 < lane < 1.1  # still in the lane the advance reached, on the bend's inner side
    assert math.degrees(h.poses[passed][2]) > 15  # turning with the bend, not back to the heading it started at
    # the same trouble on a straight leg, or with the route off: the usual sidestep, back to the original heading
    for kwargs, params in (({}, {}), ({"leg_path": left_bend()}, {"route_ahead_m": 0.0})):
        plain = tree_harness("infer", script, prefill=DRIVE, robot=WalledRobot(walls=robot.walls), params=params,
                             **kwargs).run(150)
        assert plain.macro_actions[:1] == ["rotate_left"]
        assert abs(math.degrees(plain.poses[-1][2])) < 3
    # a bend the other way does not change the side (the trouble is still on the right) nor the pass
    away = tree_harness("infer", script, prefill=DRIVE, robot=WalledRobot(walls=robot.walls),
                        leg_path=left_bend(-1.0)).run(150)
    assert away.macro_actions[:1] == ["rotate_left"] and abs(math.degrees(away.poses[-1][2])) < 3


def test_a_pass_along_the_route_is_guarded_too(tree_harness):
    # a wall across the lane the advance reached, 1 m on: the pass along the bend stops short of it, as a failure
    robot = WalledRobot(walls=[((2.6, 0.4), (2.6, 2.5))])
    h = tree_harness("infer", "ok*5, ood:R*4, ood:R*10, ok*100", prefill=DRIVE, robot=robot, leg_path=left_bend(),
                     params={"guard_clearance_m": 0.6}).run(150)
    assert h.macro_actions[0] == "rotate_left"
    assert any(kind == "blocked" and d.startswith("rotate_left") for _, kind, d in h.events)
    assert robot.distance_to_walls() > 0.22 + 0.2


def backtrack_runs(h) -> list[float]:
    """The length of each reversing stretch the harness robot drove (m)."""
    reversing = [i for i, c in enumerate(h.tick_commands) if c is not None and c[0] < 0]
    runs, start = [], reversing[0]
    for a, b in zip(reversing, reversing[1:] + [None]):
        if b != a + 1:
            runs.append(sum(-h.tick_commands[i][0] for i in range(start, a + 1)) * 0.1)
            start = b
    return runs


def test_a_second_visit_backtracks_further_but_a_second_attempt_does_not(tree_harness):
    params = {"backtrack_m": 0.5, "backtrack_far_m": 1.5, "grace_m": 0.0}
    # both sides OOD: no sidestep is ever chosen, so every attempt backtracks
    revisit = tree_harness("infer", "ok*5, ood:LR*4, ok*20, ood:LR*4, ok*60", prefill=DRIVE, params=params).run(120)
    assert revisit.macro_actions == ["backtrack", "backtrack"] and revisit.help_reason is None
    runs = backtrack_runs(revisit)  # recovered, drove back into it: the second goes further
    assert len(runs) == 2 and abs(runs[0] - 0.5) < 0.06 and abs(runs[1] - 1.5) < 0.06
    # attempts of one recovery that never got going again (a dead end) keep to backtrack_m: no slower to ask for help
    stuck = tree_harness("infer", "ok*5, ood:LR*400", prefill=DRIVE, params={**params, "t_max_tries": 3}).run(300)
    assert stuck.macro_actions == ["backtrack"] * 3 and stuck.help_reason is not None
    assert all(abs(r - 0.5) < 0.06 for r in backtrack_runs(stuck))

def test_memory_counts_tries_near_a_place_within_the_episode():
    m = RecoveryMemory()
    m.record("rotate_left", (0.0, 0.0, 0.0), 10.0)
    m.record("backtrack", (5.0, 0.0, 0.0), 12.0)
    assert len(m.near("rotate_left", (1.0, 1.0), 2.0)) == 1
    assert m.near("rotate_left", (3.0, 0.0), 2.0) == []  # elsewhere
    assert m.near("rotate_left", (0.0, 0.0), 2.0, since_s=11.0) == []  # an earlier episode
    assert m.near("rotate_left", (0.0, 0.0), 0.0) == []  # radius 0: memory off


def test_the_filter_holds_the_side_through_a_flickering_heatmap():
    # right-side trouble for 6 ticks, then two ticks whose heatmap flickers to the left
    script = "ok*3, ood:R*6, ood:L*2"
    params = {"n_consecutive": 3}  # the window: the bins' majority over the last 3 OOD ticks

    def bins_after(heat_filter: float) -> tuple:
        h = TreeHarness("infer", ScriptedPolicy(script), params={**params, "heat_filter": heat_filter})
        h.run(11, until_help=False)
        return h.value("/detection_bins"), h.value("/heat_lean")

    window_bins, window_lean = bins_after(0.0)
    assert window_bins == (True, False, False)  # the last 3 ticks' majority: two flickers turn it round
    filtered_bins, filtered_lean = bins_after(0.85)
    assert filtered_bins == (False, False, True)  # the filtered map still says right
    assert filtered_lean > 0 > window_lean


def creep_said(h) -> str:
    """The feedback of the Creep node that ran."""
    return " ".join(n.feedback_message for n in h.root.iterate() if n.name.endswith("Creep") and n.feedback_message)


def test_the_creep_never_drives_blind(tree_harness):
    # after a left sidestep tried here, the other side: turn right, then creep — which needs a scan and the guard on
    script = "ok*5, ood:R*3, ok*20, ood:M*6, ok*40"
    params = {"advance_m": 0.0, "turn_back": False, "pass_m": 0.0, "grace_m": 0.0}
    no_scan = tree_harness("infer", script, prefill=DRIVE, params=params).run(70)  # RecordingRobot: no RangeSensor
    # without a scan no heading is known to be clear: neither the turn nor the creep starts
    assert "rotate_right" not in no_scan.macro_actions and "Creep" not in no_scan.active
    assert no_scan.macro_actions[:2] == ["rotate_left", "backtrack"]
    guard_off = tree_harness("infer", script, prefill=DRIVE, robot=WalledRobot(),
                             params={**params, "guard_clearance_m": 0.0}).run(70)
    assert "guard is off" in creep_said(guard_off)
    still_ood = "ok*5, ood:R*3, ok*20, ood:M*40, ok*40"  # OOD through the creep: it drives its whole distance
    ok = tree_harness("infer", still_ood, prefill=DRIVE, robot=WalledRobot(), params=params).run(90)
    crept = [c for c, a in zip(ok.tick_commands, ok.active) if a == "Creep" and c is not None]
    assert crept and all(0 < v <= 0.4 + 1e-9 for v, _ in crept)  # the policy's 0.5 m/s, capped


def test_the_creep_goes_on_with_a_view_ood_everywhere_only_while_that_view_changes(tree_harness):
    # after a left sidestep tried here, the other side: turn right, then creep, with every bin OOD (a wall beside,
    # clutter behind). A working camera's view changes as the robot turns: the creep drives, capped. A dead
    # camera's does not (the same scores tick after tick): it refuses without driving.
    script = "ok*5, ood:R*3, ok*20, ood:LMR*40, ok*40"
    params = {"advance_m": 0.0, "turn_back": False, "pass_m": 0.0, "grace_m": 0.0}
    live = tree_harness("infer", ScriptedPolicy(script, live_view=True), prefill=DRIVE, robot=WalledRobot(),
                        params=params).run(90)
    assert live.macro_actions[:3] == ["rotate_left", "rotate_right", "creep"]
    crept = [c for c, a in zip(live.tick_commands, live.active) if a == "Creep" and c is not None]
    assert crept and all(0 < v <= 0.4 + 1e-9 for v, _ in crept)
    dead = tree_harness("infer", ScriptedPolicy(script), prefill=DRIVE, robot=WalledRobot(), params=params).run(90)
    assert dead.macro_actions[:3] == ["rotate_left", "rotate_right", "creep"]
    assert "still" in creep_said(dead) and "Creep" not in dead.active


def test_the_other_side_turns_only_where_it_would_face_free_space(tree_harness):
    # the left sidestep was tried; right of the robot, 45° off its heading, stands a short wall about 0.45 m away
    # (the robot is at (0.82, 0.44), heading 0.6 rad, when the trouble ahead comes), and ahead is clear: turning
    # right would face the wall, so the robot creeps on from the heading it has
    def run(walls):
        return tree_harness("infer", "ok*5, ood:R*3, ok*20, ood:M*30, ok*60", prefill=DRIVE, robot=WalledRobot(walls=walls),
                            params={"advance_m": 0.0, "turn_back": False, "pass_m": 0.0, "grace_m": 0.0}).run(120)

    h = run([])  # nothing near: turn right, then creep
    assert h.macro_actions[:3] == ["rotate_left", "rotate_right", "creep"]
    wall = run([((1.25, 0.15), (1.32, 0.40))])  # across the right-45° ray
    assert wall.macro_actions[:2] == ["rotate_left", "creep"] and "RotateRight" not in wall.active
    creep_at = wall.active.index("Creep")
    assert abs(wall.poses[creep_at][2] - wall.poses[27][2]) < 0.05  # no turn between the detection and the creep
    crept = [c for c, a in zip(wall.tick_commands, wall.active) if a == "Creep" and c is not None]
    assert crept and all(0 < v <= 0.4 + 1e-9 for v, _ in crept)
    assert "rotate_right" not in wall.macro_actions


def test_path_clear_looks_along_a_heading_to_one_side():
    from py_trees.common import Status

    from infer_bt.bt.conditions import PathClear
    from infer_bt.bt.services import GuardedRobot, Services

    # a wall to the front-left: 45° left is blocked, 45° right and straight ahead are clear
    robot = WalledRobot(walls=[((0.5, 0.3), (0.5, 3.0))])
    services = Services(GuardedRobot(robot), ScriptedPolicy("ok*5"))
    services.observation = robot.observe()

    def status(side, angle):
        node = PathClear(name="c", services=services, side=side, angle_deg=angle, distance_m=1.0)
        node.tick_once()
        return node.status

    assert status("left", 45.0) == Status.FAILURE
    assert status("right", 45.0) == Status.SUCCESS
    assert status("left", 0.0) == Status.SUCCESS
    services_blind = Services(GuardedRobot(RecordingRobot()), ScriptedPolicy("ok"))
    node = PathClear(name="c", services=services_blind, side="left", angle_deg=0.0, distance_m=1.0)
    node.tick_once()
    assert node.status == Status.FAILURE and node.feedback_message == "no range scan"


def test_the_simulated_robot_is_guarded_by_the_camera_estimate_not_the_simulator():
    from infer_bt.bt.services import GuardedRobot, Services
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.robot import RangeSensor
    from infer_bt.sim.robot import SimRobot
    from infer_bt.sim.spec import WorldSpec

    robot = SimRobot(WorldSpec.model_validate({"style": "campus", "segments": [{"kind": "corridor", "length_m": 20}]}),
                     seed=3)
    assert not isinstance(robot, RangeSensor)  # the simulator offers no range sensor: its geometry is ground truth
    services = Services(GuardedRobot(robot), OODAwarePolicy.load("default"))
    services.observation = robot.observe()
    scan = services.ranges()
    assert scan is not None and scan.source == "free-space net" and len(scan.ranges) == 24
    assert np.all(np.isfinite(scan.ranges)) and scan.ranges.min() >= scan.min_range


def test_the_guard_report_scores_both_shipped_nets_against_the_renderers_depth():
    from infer_bt.evaluation.guard_report import guard_report
    from infer_bt.ood.policy import OODAwarePolicy

    policy = OODAwarePolicy.load("default")
    r = guard_report(policy.folder, policy.model.cfg.rig().column_angles(), episodes=2, seed=7)
    assert set(r["nets"]) == {"ranges.pt", "proximity.pt"} and r["frames"] > 50
    assert r["clear_frames"] + r["near_frames"] <= r["frames"]
    for v in r["nets"].values():
        assert v["false_block_rate"] is None or 0.0 <= v["false_block_rate"] <= 1.0


def test_the_guard_says_on_which_side_it_saw_what_stopped_a_motion():
    assert blocking(scan_of({12: 0.5}), 0.5, 0.6).side == "left"
    assert blocking(scan_of({-12: 0.5}), 0.5, 0.6).side == "right"
    assert blocking(scan_of({0: 0.5}), 0.5, 0.6).side == "ahead"
    m = RecoveryMemory()
    m.record("rotate_left", (0.0, 0.0, 0.0), 1.0).blocked_side = "right"
    m.record("rotate_left", (0.0, 0.0, 0.0), 2.0)  # a try the guard never stopped
    assert len(m.near("rotate_left", (0.0, 0.0), 1.0)) == 2
    assert len(m.near("rotate_left", (0.0, 0.0), 1.0, blocked_on="right")) == 1
    assert m.near("rotate_left", (0.0, 0.0), 1.0, blocked_on="left") == []


def test_a_sidestep_stopped_by_what_it_stepped_away_from_steps_further_the_same_way(tree_harness):
    # trouble on the right; what the robot steps away from reaches 0.75 m left of its line, so the left sidestep's
    # pass runs into its end, on the robot's right: the step was too short, and the tree steps left again, further
    robot = WalledRobot(walls=[((2.0, -5.0), (2.0, 0.75))])
    h = tree_harness("infer", "ok*5, ood:R*4, ood:M*30, ok*200", prefill=DRIVE, robot=robot,
                     params={"guard_clearance_m": 0.6, "memory_radius_m": 3.0})
    h.run(250)
    blocked = [d for _, kind, d in h.events if kind == "blocked"]
    assert blocked and blocked[0].startswith("rotate_left blocked") and blocked[0].split("(")[0].endswith("right ")
    assert h.macro_actions[:2] == ["rotate_left", "rotate_left"] and h.help_reason is None
    assert max(p[0] for p in h.poses) > 2.5 and min(p[1] for p in h.poses[-20:]) > 0.75 + 0.22  # past its end
    assert robot.distance_to_walls() > 0.22 + 0.2
    # where the pass is stopped on the side it stepped to (a wall across the way it went), the other side is tried
    walled = tree_harness("infer", "ok*5, ood:R*4, ood:M*30, ok*200", prefill=DRIVE,
                          robot=WalledRobot(walls=[((2.0, 0.0), (2.0, 5.0))]),
                          params={"guard_clearance_m": 0.6, "memory_radius_m": 3.0}).run(200)
    assert walled.macro_actions[:2] == ["rotate_left", "rotate_right"]


class SluggishRobot(RecordingRobot):
    """A harness robot whose yaw rate follows its commands within the platform's angular acceleration limit, as the
    simulated one's does: a turn's commands and the angle it turns then differ."""

    def __init__(self):
        super().__init__()
        self.omega = 0.0

    def command(self, v: float, omega: float) -> None:
        v, omega = self.limits.clamp(v, omega)
        step = self.limits.alpha * 0.1
        self.omega = float(np.clip(omega, self.omega - step, self.omega + step))
        super().command(v, self.omega)


def test_a_backtrack_undoes_a_sidestep_back_to_the_heading_it_started_from(tree_harness):
    # trouble on the right that stays after the sidestep (both sides then): the sidestep left is followed by a
    # backtrack, which must undo the sidestep's turns to the headings they began at, not by their commanded angles
    script = "ok*5, ood:R*4, ood:LR*120"
    params = {"guard_clearance_m": 0.0, "memory_radius_m": 0.0, "backtrack_m": 3.2, "t_max_tries": 2}
    h = tree_harness("infer", script, prefill=DRIVE, robot=SluggishRobot(), params=params).run(200)
    assert h.macro_actions[:2] == ["rotate_left", "backtrack"]
    i = h.active.index("Backtrack")
    end = next(j for j in range(i, len(h.active)) if h.active[j] != "Backtrack")
    start_yaw = h.poses[h.active.index("RotateLeft")][2]
    assert abs(math.degrees(math.remainder(h.poses[end][2] - start_yaw, math.tau))) < 2.0
    # and the retraced path ends where the sidestep began (the straight stretches replayed, reversed)
    start_xy = np.asarray(h.poses[h.active.index("RotateLeft")][:2])
    assert np.linalg.norm(np.asarray(h.poses[end][:2]) - start_xy) < 0.15


def test_an_undone_turn_aims_at_the_recorded_heading_not_the_commanded_angle():
    from infer_bt.recovery.action_buffer import ActionBuffer
    from infer_bt.recovery.motion import TurnBack as _Turn
    from infer_bt.recovery.motion import undo_plan
    buf = ActionBuffer()
    buf.push(0.5, 0.0, yaw=0.0)
    for k in range(6):  # 0.9 rad commanded; the robot, lagging, turned 0.7 rad (the yaws recorded before each tick)
        buf.push(0.0, 1.5, yaw=0.7 * k / 6)
    buf.push(0.5, 0.0, yaw=0.7)
    plan = undo_plan(buf.take_reverse_with_yaw(), max_speed=0.5)
    turns = [p for p in plan if isinstance(p, _Turn)]
    assert len(plan) == 3 and len(turns) == 1 and plan[0][0] < 0 and plan[2][0] < 0
    turns[0].start(np.array([0.0, 0.0, 0.72]))
    assert abs(turns[0].remaining - (-0.72)) < 1e-9  # back to the heading the turn began at
    unrecorded = ActionBuffer()
    for _ in range(6):
        unrecorded.push(0.0, 1.5)
    (fallback,) = undo_plan(unrecorded.take_reverse_with_yaw(), max_speed=0.5)
    fallback.start(np.array([0.0, 0.0, 0.72]))
    assert abs(fallback.remaining - (-0.9)) < 1e-9  # no heading recorded: the commanded angle, as before


def test_route_turns_looks_along_the_leg_path_from_the_robot():
    from py_trees.common import Status

    from infer_bt.bt.conditions import RouteTurns
    from infer_bt.bt.services import GuardedRobot, Services, executive_blackboard

    # an L-shaped path: 5 m east, then north; the robot 1 m before the corner, heading east
    path = np.array([(float(x), 0.0) for x in range(6)] + [(5.0, float(y)) for y in range(1, 6)])
    pose = np.array([4.0, 0.0, 0.0])
    leg = LegPath.of(path)
    assert leg.bearing_ahead(pose, 0.5) == pytest.approx(0.0)
    assert np.degrees(leg.bearing_ahead(pose, 3.0)) == pytest.approx(63.4, abs=0.1)  # the point (5, 2)
    assert np.degrees(leg.bearing_ahead(pose, 100.0)) == pytest.approx(78.7, abs=0.1)  # past the end: its last point
    # facing north already, the same point lies to the right
    assert leg.bearing_ahead(np.array([4.0, 0.0, np.pi / 2]), 3.0) < 0
    # where the robot is along it: 0.5 m right of the first stretch, 1 m left of the second (after the corner)
    assert leg.locate((2.0, -0.5)) == pytest.approx((2.0, -0.5))
    assert leg.locate((4.0, 3.0)) == pytest.approx((8.0, 1.0))
    assert leg.point(8.0, 1.0) == pytest.approx((4.0, 3.0))

    services = Services(GuardedRobot(RecordingRobot()), ScriptedPolicy("ok"))
    bb = executive_blackboard("test")
    bb.leg_path = leg
    writer = py_trees.blackboard.Client(name="pose")
    writer.register_key("pose", access=py_trees.common.Access.WRITE, remap_to="/pose")
    writer.pose = pose

    def status(side, ahead_m, min_deg=20.0):
        node = RouteTurns(name="r", services=services, side=side, ahead_m=ahead_m, min_deg=min_deg)
        node.setup_ports(RouteTurns.DEFAULT_KEYS)
        node.tick_once()
        return node.status, node.feedback_message

    assert status("left", 3.0) == (Status.SUCCESS, "the path 3 m on lies +63° off the heading")
    assert status("right", 3.0)[0] == Status.FAILURE
    assert status("left", 3.0, min_deg=70.0)[0] == Status.FAILURE
    assert status("left", 0.5)[0] == Status.FAILURE  # not yet at the corner
    assert status("left", 0.0) == (Status.FAILURE, "route off")


def test_a_second_visit_with_the_trouble_placed_nowhere_sidesteps(tree_harness):
    # a coarse heatmap (the gnm's) can flag the way ahead with no bin OOD: backtracking again would only bring the
    # robot back to it, so the second visit sidesteps as when the middle bin is OOD
    params = {"backtrack_m": 0.5, "grace_m": 0.0}
    unplaced = tree_harness("infer", "ok*5, ood*4, ok*20, ood*4, ok*60", prefill=DRIVE, params=params).run(120)
    assert unplaced.macro_actions[0] == "backtrack"
    assert unplaced.macro_actions[1] in ("rotate_left", "rotate_right") and unplaced.help_reason is None
