"""The goal-conditioned policy (gnm): training, the goal chain, infeasible goals."""

import numpy as np
import pytest
import torch

from infer_bt.data.collect import collect
from infer_bt.policy.config import PolicyConfig, TrainConfig
from infer_bt.policy.gnm import DISTANCE, GNMPolicy, oracle_goal_index, with_goal
from infer_bt.policy.goal_chain import GoalChain
from infer_bt.sim.render import CameraRig

TINY_GNM = dict(arch="gnm", image=(24, 32), latent=8, hidden=16, channels=(8, 8, 8, 8), context=2)


@pytest.fixture
def goal_data(tmp_path):
    rig = CameraRig(width=32, height=24)
    collect(tmp_path / "tr", episodes=3, seed=0, steps=40, rig=rig, length_m=12.0, goals_every_m=2.0)
    return tmp_path / "tr"


def test_the_collector_saves_a_goal_chain_beside_the_frames(goal_data):
    from infer_bt.data.episodes import iter_episodes, read_manifest

    assert read_manifest(goal_data)["config"]["goals_every_m"] == 2.0
    ep = next(iter(iter_episodes(goal_data)))
    assert ep.goal_images.shape[1:] == ep.images.shape[1:] and ep.goal_images.dtype == np.uint8
    assert np.allclose(np.diff(ep.goal_s)[:-1], 2.0) and ep.goal_s[-1] == pytest.approx(12.0, abs=0.3)
    assert len({ep.goal_images[i].tobytes() for i in range(len(ep.goal_s))}) == len(ep.goal_s)  # views differ


def test_a_tiny_gnm_trains_and_its_loss_falls(goal_data):
    from infer_bt.policy.train import load_checkpoint, save_checkpoint
    from infer_bt.policy.train_gnm import train_gnm

    model, metrics = train_gnm(goal_data, PolicyConfig(**TINY_GNM), TrainConfig(epochs=6, batch=4, threads=1, lr=3e-3), seed=0)
    losses = [h["loss"] for h in metrics["history"]]
    assert losses[-1] < 0.7 * losses[0], losses
    assert {"val_distance_mae_m", "val_other_route_distance_m"} <= set(metrics["history"][-1])
    # the detector interface's view of it: a 6-channel encoder, a coarser map, outputs (v, w, distance)
    assert model.fm_shape[1:] == (2, 2) and model.goal_conditioned
    x = torch.rand(1, 5, 3, 6, 24, 32)
    out, mu, logvar, state = model(x)
    assert out.shape == (1, 5, 3) and mu.shape == (1, 5, 8) and state.shape == (1, 2, 8)
    # the context carries over: five frames at once equal one at a time with the state passed on
    step_state, outs = None, []
    for t in range(5):
        o, _, _, step_state = model(x[:, t : t + 1], step_state)
        outs.append(o)
    assert torch.allclose(torch.cat(outs, 1), out, atol=1e-5)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        save_checkpoint(Path(d) / "policy.pt", model, goal_data, TrainConfig(), 0, metrics)
        back, _ = load_checkpoint(Path(d) / "policy.pt")
    assert isinstance(back, GNMPolicy) and torch.allclose(back(x)[0], out)


def test_the_goal_chain_advances_on_a_scripted_distance_head():
    views = np.arange(4, dtype=np.uint8)[:, None, None, None, None] * np.ones((4, 3, 2, 2, 3), np.uint8)
    chain = GoalChain(views, np.array([2.0, 4.0, 6.0, 8.0]), advance_m=1.0)
    assert chain.index == 0 and chain.current[0, 0, 0, 0] == 0
    assert not chain.update(2.5) and not chain.update(1.2, 3.0)  # still far, and the next one is farther
    assert chain.update(0.9) and chain.index == 1  # near enough: on to the next view
    assert chain.update(2.0, 1.5) and chain.index == 2  # the next reads nearer: the robot got ahead of the chain
    assert chain.update(0.5) and chain.at_end and chain.next is None
    assert not chain.update(0.0) and chain.index == 3  # the last view stays the goal
    assert chain.advances == 3


def test_the_chain_does_not_run_ahead_of_the_robot():
    views = np.zeros((6, 3, 2, 2, 3), np.uint8)
    chain = GoalChain(views, np.arange(2.0, 14.0, 2.0), advance_m=1.0, min_travel_m=1.0)
    assert chain.update(0.5, xy=(0.0, 0.0)) and chain.index == 1
    # the head reads the next goal nearer on every tick while the robot stands still: the chain waits for travel
    assert not chain.update(3.0, 2.9, xy=(0.2, 0.0)) and not chain.update(0.5, xy=(0.9, 0.0))
    assert chain.update(3.0, 2.9, xy=(1.1, 0.0)) and chain.index == 2
    assert not chain.update(0.2, xy=(1.5, 0.0)) and chain.index == 2


def test_an_infeasible_goal_replaces_the_rest_of_the_chain():
    views = np.zeros((4, 3, 2, 2, 3), np.uint8)
    chain = GoalChain(views, np.array([2.0, 4.0, 6.0, 8.0]))
    chain.update(0.5)
    chain.replace_rest(np.full((3, 2, 2, 3), 9, np.uint8))
    assert len(chain) == 2 and chain.at_end and chain.current[0, 0, 0, 0] == 9
    assert not chain.update(0.1)


def test_a_chain_that_does_not_move_on_while_the_robot_drives_on_stalls():
    views = np.zeros((6, 3, 2, 2, 3), np.uint8)
    chain = GoalChain(views, np.arange(2.0, 14.0, 2.0))  # 2 m apart: stalled beyond 4 spacings, 8 m
    assert chain.stall_m == 8.0 and chain.since_moved_m is None and not chain.stalled
    assert chain.update(0.5, xy=(0.0, 0.0)) and chain.since_moved_m == 0.0
    assert not chain.update(3.0, xy=(7.9, 0.0)) and not chain.stalled
    assert not chain.update(3.0, xy=(8.1, 0.0)) and chain.stalled
    assert chain.update(0.5, xy=(8.2, 0.0)) and not chain.stalled  # it moved on: counted from here again
    # an infeasible goal ends the chain; the robot driving on toward it stalls the chain all the same
    chain.replace_rest(np.ones((3, 2, 2, 3), np.uint8))
    assert chain.at_end and not chain.update(3.0, xy=(17.0, 0.0)) and chain.stalled
    assert GoalChain(views, np.arange(2.0, 14.0, 2.0), stall_m=0.0).stall_m is None  # 0: never stalls


def test_a_stalled_chain_reads_out_of_reach_and_says_why():
    from infer_bt.ood.perception import Perception

    p = Perception((0.5, 0.0), 1.0, 1.0, 2.0, False, np.zeros((4, 12)), np.zeros(3), np.zeros(3, bool), None, 0,
                   goal_distance_m=2.0, goal_bound_m=5.0, goal_index=3, goal_since_m=9.0, goal_stall_m=8.0)
    assert p.goal_unreachable and p.goal_stalled and not p.goal_far
    assert "the goal is not reachable from here (no goal reached in the last 9.0 m > 8.0 m)" in p.describe()


def test_frames_are_paired_with_the_goal_a_chain_shows_them():
    goal_s = np.array([2.0, 4.0, 6.0])
    assert oracle_goal_index(goal_s, np.array([0.0, 0.9, 1.1, 3.5, 5.5, 9.0]), 1.0).tolist() == [0, 0, 1, 2, 2, 2]
    img = np.zeros((2, 3, 4, 5, 3), np.uint8)
    paired = with_goal(img, np.ones((3, 4, 5, 3), np.uint8))
    assert paired.shape == (2, 3, 4, 5, 6) and paired[..., 3:].min() == 1 and paired[..., :3].max() == 0


def test_an_infeasible_goal_ends_in_get_help_saying_the_goal_is_unreachable(tree_harness):
    # the score detects the goal from beyond the wall, and falls under its band as the robot looks about; the goal
    # check, failing throughout, holds the recovery until the help request
    h = tree_harness("infer", "ok*10, infeasible*8, goal*400").run(400)
    assert h.help_reason is not None, h.macro_actions
    assert "the goal is not reachable from here" in h.help_reason
    # it looks left, then right across, in place; the third attempt (nothing localised) backs up
    assert h.macro_actions == ["rotate_left", "rotate_right", "backtrack"]


def test_clutter_that_hides_the_goal_is_side_stepped_not_looked_about_for(tree_harness):
    h = tree_harness("infer", "ok*10, infeasible:L*4, ok*100").run(100)  # the goal out of reach, the left bin OOD
    assert h.macro_actions == ["rotate_right"] and h.help_reason is None  # the sidestep away from it, no look left


def test_the_goal_check_alone_starts_no_recovery_and_one_that_clears_ends(tree_harness):
    h = tree_harness("infer", "ok*10, goal*100").run(100)  # a reachable goal the head misreads on a long route
    assert h.macro_actions == [] and h.help_reason is None
    h = tree_harness("infer", "ok*10, ood:R*4, ok*100").run(100)  # the same recovery, its goal within reach
    assert h.macro_actions == ["rotate_left"] and h.help_reason is None


def test_a_path_follower_never_takes_the_goal_branch(tree_harness):
    h = tree_harness("infer", "ok*10, ood*400").run(400)
    assert h.help_reason is not None and "goal" not in h.help_reason
    assert "rotate_left" not in h.macro_actions  # nothing localised: backtracks, as before
    assert DISTANCE == 2


@pytest.fixture
def tiny_gnm_folder(tmp_path, goal_data):
    from infer_bt.policy.train import save_checkpoint
    from infer_bt.policy.train_gnm import train_gnm
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    rig = CameraRig(width=32, height=24)
    collect(tmp_path / "cal", episodes=4, seed=0, steps=40, rig=rig, length_m=12.0, split="calibration", goals_every_m=2.0)
    model, metrics = train_gnm(goal_data, PolicyConfig(**TINY_GNM), TrainConfig(epochs=2, batch=4, threads=1), seed=0)
    folder = tmp_path / "gnm"
    folder.mkdir()
    save_checkpoint(folder / "policy.pt", model, goal_data, TrainConfig(), 0, metrics)
    # 3 calibration windows: a band at alpha 0.5 can fire
    result = calibrate(model, tmp_path / "cal", CalibrationConfig(T=20, alpha=0.5, onset_alpha=0.5, change_alpha=0.0))
    result.write(folder)
    return folder


def test_a_gnm_folder_is_calibrated_with_its_goal_check_and_runs_an_infeasible_goal(tiny_gnm_folder):
    import json

    from infer_bt.mission.runner import MissionRunner
    from infer_bt.mission.schema import MissionSpec
    from infer_bt.ood.model_folder import is_goal_conditioned
    from infer_bt.ood.policy import OODAwarePolicy

    cal = json.loads((tiny_gnm_folder / "band.json").read_text())
    assert set(cal["scores"]) == {"kl", "mahalanobis", "patch"} and cal["goal"]["bound_m"] >= 0
    assert is_goal_conditioned(tiny_gnm_folder) and not is_goal_conditioned("default")
    policy = OODAwarePolicy.load(tiny_gnm_folder)
    assert policy.goal_conditioned and policy.goal_bound_m == cal["goal"]["bound_m"]
    mission = MissionSpec.model_validate({
        "name": "nf4", "policy": str(tiny_gnm_folder), "world": {"segments": [{"kind": "corridor", "length_m": 12}]},
        "legs": [{"name": "a", "end_m": 10, "time_budget_s": 6, "goal_every_m": 2.0}],
        "failures": [{"type": "infeasible_goal", "t_s": 2.0, "side": "left"}]})
    runner = MissionRunner(mission, "infer", policy=policy)
    before = runner.robot.route_goal_views(2.0, 0.0, 10.0)[0]
    rec = runner.run()
    chain = policy.goal_chain
    assert rec.failures and rec.failures[0]["type"] == "infeasible_goal"
    assert chain.at_end and np.isnan(chain.s[-1])  # the rest of the chain became the one view from beyond the wall
    assert not any(np.array_equal(chain.current, b) for b in before)
    p = runner.perception()
    assert p.goal_distance_m is not None and p.goal_bound_m == policy.goal_bound_m


def test_an_infeasible_goal_or_goal_views_with_a_path_follower_is_refused_at_its_line(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text("name: m\nworld:\n  segments: [{kind: corridor, length_m: 30}]\nlegs:\n"
                 "  - {name: a, end_m: 25, time_budget_s: 90, goal_every_m: 2.0}\n")
    code, _, err = run_cli("validate", p)
    assert code == 2 and err.startswith(f"{p}:5: legs.0.goal_every_m: goal views need a goal-conditioned policy"), err


def test_eval_runs_by_default_the_scenarios_each_policy_can_run():
    from infer_bt.cli.inputs import runs_by_default as _runs_by_default
    from infer_bt.mission.schema import load_mission
    from infer_bt.shipped import scenario_missions

    missions = [load_mission(p) for p in scenario_missions()]
    path_follower = sorted(m.name for m in missions if _runs_by_default(m, "default"))
    goal_conditioned = sorted(m.name for m in missions if _runs_by_default(m, "gnm"))
    assert path_follower == ["nf1_sensor_failure", "nf2_dead_end", "nf2_local_minimum", "nf3_dynamic_obstacle"]
    assert goal_conditioned == ["nf1_sensor_failure", "nf3_dynamic_obstacle", "nf4_infeasible_goal",
                                "nf4_infeasible_goal_easy"]


def test_goal_views_are_recorded_without_the_missions_failures():
    from infer_bt.sim.render import Dynamic
    from infer_bt.sim.robot import SimRobot
    from infer_bt.sim.spec import FailureSpec

    from .conftest import world_spec

    spec = world_spec("corridor", 20.0)
    blocked = SimRobot(spec, seed=3, failures=[FailureSpec(type="local_minimum", at_m=6.0, side="right")], rig=CameraRig(32, 24))
    clear = SimRobot(spec, seed=3, rig=CameraRig(32, 24))
    pose = blocked.world.route.pose_at(4.5)
    with_clutter = blocked.renderer.render(pose, Dynamic.empty())
    assert not np.array_equal(with_clutter, clear.goal_view(pose))  # the clutter is in the robot's own view ...
    assert np.array_equal(blocked.goal_view(pose), clear.goal_view(pose))  # ... not in the route's goal views


def test_the_patch_gaussians_read_a_gnm_view_alone_whatever_its_goal(tiny_gnm_folder):
    from infer_bt.ood.policy import OODAwarePolicy

    rng = np.random.default_rng(0)
    views = rng.integers(0, 255, (6, 3, 24, 32, 3), dtype=np.uint8)
    goal_a, goal_b = (rng.integers(0, 255, (3, 24, 32, 3), dtype=np.uint8) for _ in range(2))
    patch = OODAwarePolicy.load(tiny_gnm_folder, "patch")
    maha = OODAwarePolicy.load(tiny_gnm_folder, "mahalanobis")

    def scores(p, goal):
        return p.detector.scores(p.model, with_goal(views, goal))

    assert np.allclose(scores(patch, goal_a), scores(patch, goal_b))  # the taps are the view's
    assert not np.allclose(scores(maha, goal_a), scores(maha, goal_b))  # μ reads the goal too
    # and the step runs with it: a heatmap over the three cameras, bins from its cells
    patch.follow_goal_views(np.stack([goal_a, goal_b]), np.array([2.0, 4.0]))
    from infer_bt.robot import Observation

    p = patch.step(Observation(images=views[0], pose=np.zeros(3), t=0.0))
    assert np.isfinite(p.score) and p.heatmap.shape == (24, 96)


def test_the_goal_check_reads_the_nearer_of_the_current_and_next_goals(goal_data, tiny_gnm_folder):
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.policy.train import load_checkpoint
    from infer_bt.training.goal_check import chain_distances, goal_distances, with_chain_goals

    model, _ = load_checkpoint(tiny_gnm_folder / "policy.pt")
    ep = next(iter(iter_episodes(goal_data)))
    now = with_chain_goals(ep, 1.0)
    after = with_chain_goals(now, 1.0, ahead=1)  # a paired episode pairs again from its views
    idx = oracle_goal_index(ep.goal_s, ep.s, 1.0)
    nxt = np.minimum(idx + 1, len(ep.goal_s) - 1)
    assert np.array_equal(after.images[..., 3:], ep.goal_images[nxt])
    assert np.array_equal(after.images[..., :3], ep.images)
    d = chain_distances(model, ep, 1.0)
    assert np.allclose(d, np.minimum(goal_distances(model, now.images), goal_distances(model, after.images)))


def test_corridor_turns_gives_every_corridor_episode_its_corners():
    from infer_bt.data.collect import KINDS, episode_world
    from infer_bt.sim.world import build_world

    for index in range(6):
        spec, seed = episode_world(0, "train", index, None, 28.0, 6.0, corridor_turns=1)
        kind = KINDS[index % len(KINDS)]
        assert spec.segments[0].kind == kind and spec.segments[0].turns == (1 if kind == "corridor" else None)
        if kind == "corridor":
            heading = build_world(spec, seed).route.heading
            assert abs(abs(heading[-1] - heading[0]) - np.pi / 2) < 0.05  # one 90° corner


def test_rollouts_of_a_gnm_follow_the_routes_goal_views(tiny_gnm_folder, tmp_path):
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.ood.policy import OODAwarePolicy

    policy = OODAwarePolicy.load(tiny_gnm_folder)
    m = collect(tmp_path / "ro", episodes=1, seed=0, steps=12, rig=policy.model.cfg.rig(), split="calibration",
                policy=policy, driver=f"policy:{tiny_gnm_folder}", goals_every_m=2.0)
    assert m["config"]["driver"].startswith("policy:") and m["counts"]["episodes"] == 1
    ep = next(iter(iter_episodes(tmp_path / "ro")))
    chain = policy.goal_chain  # the chain it steered by is the one saved beside the frames
    assert chain is not None and np.array_equal(chain.images, ep.goal_images)


def test_goal_switches_are_the_frames_whose_chain_goal_changes(goal_data):
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.training.goal_check import goal_switch_ticks

    ep = next(iter(iter_episodes(goal_data)))
    idx = oracle_goal_index(ep.goal_s, ep.s, 1.0)
    marks = goal_switch_ticks(ep, 1.0)
    assert not marks[0] and marks.sum() == len(set(idx.tolist())) - 1
    assert all(idx[i] != idx[i - 1] for i in np.flatnonzero(marks))


def test_a_goal_switch_restarts_the_onset_channels_level(tiny_gnm_folder):
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.robot import Observation

    rng = np.random.default_rng(1)
    view = rng.integers(0, 255, (3, 24, 32, 3), dtype=np.uint8)
    goals = rng.integers(0, 255, (3, 3, 24, 32, 3), dtype=np.uint8)
    policy = OODAwarePolicy.load(tiny_gnm_folder)
    assert policy.alarm.onset is not None
    chain = policy.follow_goal_views(goals, np.array([2.0, 4.0, 6.0]))
    chain.advance_m = -1.0  # hold the chain where the test puts it (the untrained head reads every goal at 0 m)
    readings = [policy.step(Observation(images=view, pose=np.zeros(3), t=0.1 * k)) for k in range(3)]
    assert readings[0].onset_level is None and readings[2].onset_level is not None
    assert [r.goal_index for r in readings] == [0, 0, 0]
    chain.index = 1  # the chain moves on: the score's level moves with the goal
    switched = policy.step(Observation(images=view, pose=np.zeros(3), t=0.3))
    assert switched.onset_level is None and switched.onset == 1.0
    assert policy.step(Observation(images=view, pose=np.zeros(3), t=0.4)).onset_level is not None


def test_the_goal_check_alone_detects_only_where_the_mission_says_so(tiny_gnm_folder):
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.robot import Observation

    rng = np.random.default_rng(2)
    views = rng.integers(0, 255, (6, 3, 24, 32, 3), dtype=np.uint8)
    goals = rng.integers(0, 255, (3, 3, 24, 32, 3), dtype=np.uint8)
    policy = OODAwarePolicy.load(tiny_gnm_folder)

    def readings(bound_m: float, detects: bool):
        policy.reset()
        policy.follow_goal_views(goals, np.array([2.0, 4.0, 6.0])).advance_m = -1.0
        policy.goal_bound_m, policy.goal_check_detects = bound_m, detects
        return [policy.step(Observation(images=v, pose=np.zeros(3), t=0.1 * k)) for k, v in enumerate(views)]

    unchecked = readings(float("inf"), False)
    by_default, detecting = readings(-1.0, False), readings(-1.0, True)  # every goal read beyond the bound
    assert all(p.goal_unreachable for p in by_default + detecting)
    assert not any(p.goal_unreachable for p in unchecked) and not all(p.ood for p in unchecked)
    # by default the goal check leaves the OOD flag to the detector: the same ticks as with no goal check at all
    assert [p.ood for p in by_default] == [p.ood for p in unchecked]
    assert all(p.ood for p in detecting)


def test_a_missions_goal_check_setting_reaches_the_policy_and_a_path_follower_refuses_it(tiny_gnm_folder, tmp_path,
                                                                                          run_cli):
    from infer_bt.mission.runner import MissionRunner
    from infer_bt.mission.schema import MissionSpec
    from infer_bt.ood.policy import OODAwarePolicy

    policy = OODAwarePolicy.load(tiny_gnm_folder)
    spec = {"name": "g", "policy": str(tiny_gnm_folder), "world": {"segments": [{"kind": "corridor", "length_m": 12}]},
            "legs": [{"name": "a", "end_m": 10, "time_budget_s": 6, "goal_every_m": 2.0}]}
    MissionRunner(MissionSpec.model_validate({**spec, "detection": {"goal_check": "detect"}}), "infer", policy=policy)
    assert policy.goal_check_detects
    MissionRunner(MissionSpec.model_validate(spec), "infer", policy=policy)  # the next run on a worker's policy
    assert not policy.goal_check_detects
    p = tmp_path / "m.yaml"
    p.write_text("name: m\nworld:\n  segments: [{kind: corridor, length_m: 30}]\nlegs:\n"
                 "  - {name: a, end_m: 25, time_budget_s: 90}\ndetection:\n  goal_check: detect\n")
    code, _, err = run_cli("validate", p)
    assert code == 2 and err.startswith(f"{p}:7: detection.goal_check: a goal check needs a goal-conditioned"), err


def test_a_stalled_chain_makes_the_step_ood(tiny_gnm_folder):
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.robot import Observation

    rng = np.random.default_rng(3)
    view = rng.integers(0, 255, (3, 24, 32, 3), dtype=np.uint8)
    goals = rng.integers(0, 255, (3, 3, 24, 32, 3), dtype=np.uint8)
    policy = OODAwarePolicy.load(tiny_gnm_folder)
    policy.goal_bound_m = float("inf")  # the distance head never reads far: only the stall can say so
    policy.follow_goal_views(goals, np.array([2.0, 4.0, 6.0])).advance_m = -1.0  # and the chain never moves on

    def at(x: float):
        return policy.step(Observation(images=view, pose=np.array([x, 0.0, 0.0]), t=0.1))

    near, far = at(0.0), at(8.5)
    assert near.goal_since_m == 0.0 and not near.goal_unreachable
    assert far.goal_stalled and far.ood and "no goal reached in the last 8.5 m" in far.describe()
