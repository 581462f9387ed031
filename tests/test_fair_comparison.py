"""A fair comparison: a blind tree that differs from `infer` only in how it picks the side, trees based on others."""

import pytest

from infer_bt.bt.tree_source import find_tree, read_tree
from infer_bt.specfile import SpecError
from infer_bt.testing import TreeHarness


def first_action(tree, seed, script="ok*10, ood:R*3, ok*200"):
    h = TreeHarness(tree, script, seed=seed)
    h.run(200)
    return h.macro_actions[0]


def test_the_matched_blind_tree_picks_its_side_by_a_seeded_coin_and_nothing_else():
    informed = {first_action("infer", s) for s in range(12)}
    blind = [first_action("infer_blind_matched", s) for s in range(12)]
    assert informed == {"rotate_left"}  # away from the trouble on the right, every time
    assert set(blind) == {"rotate_left", "rotate_right"}  # either side, whatever the heatmap says
    assert blind == [first_action("infer_blind_matched", s) for s in range(12)]  # the same seed, the same choice
    # what is not a side is decided as in infer: trouble everywhere backtracks, in both trees
    everywhere = "ok*10, ood*3, ok*200"
    assert {first_action("infer_blind_matched", s, everywhere) for s in range(6)} == {first_action("infer", 0, everywhere)}


def test_a_tree_based_on_another_takes_its_nodes_and_sets_its_values(tmp_path):
    base = read_tree(find_tree("infer"))
    (tmp_path / "t.yaml").write_text("name: mine\nbased_on: infer\nparameters:\n  - t_max_tries: 5\n")
    mine = read_tree(tmp_path / "t.yaml")
    assert mine.name == "mine" and set(mine.bt_index) == set(base.bt_index)
    assert mine.parameters["t_max_tries"].value == 5 and base.parameters["t_max_tries"].value != 5
    (tmp_path / "u.yaml").write_text("based_on: t.yaml\nparameters:\n  - k_clear: 7\n")  # a path beside it
    chained = read_tree(tmp_path / "u.yaml")
    assert chained.parameters["t_max_tries"].value == 5 and chained.parameters["k_clear"].value == 7


@pytest.mark.parametrize("text,field", [
    ("based_on: infer\nroot: Perceive\n", "root"),
    ("based_on: nowhere\n", None),
    ("based_on: c.yaml\n", "based_on"),
    ("based_on: infer\nparameters:\n  - t_max_tries: 0\n", "parameters.t_max_tries"),
])
def test_a_bad_base_is_bad_input_at_its_line(tmp_path, text, field):
    (tmp_path / "c.yaml").write_text(text)
    with pytest.raises(SpecError) as e:
        read_tree(tmp_path / "c.yaml")
    assert field is None or e.value.field == field


def test_nf4s_infeasible_goal_is_a_stretch_already_driven_and_the_easy_one_is_beyond_the_wall(tmp_path):
    import numpy as np

    from infer_bt.mission.schema import load_mission
    from infer_bt.shipped import missions
    from infer_bt.sim.failures import infeasible_goal_pose
    from infer_bt.sim.robot import SimRobot

    hard, easy = (load_mission(missions()[n]) for n in ("nf4_infeasible_goal", "nf4_infeasible_goal_easy"))
    assert hard.failures[0].goal == "passed" and easy.failures[0].goal == "beyond_wall"
    world = SimRobot(hard.world, seed=0, render=False).world
    route = world.route
    passed = infeasible_goal_pose(world, 8.0, "left", "passed")
    k, s, lateral = route.project(passed[:2])
    assert s == pytest.approx(3.0, abs=0.05) and abs(lateral) < 1e-6  # on the route, 5 m back, facing along it
    assert abs((passed[2] - route.heading[k] + np.pi) % (2 * np.pi) - np.pi) < 1e-6
    beyond = infeasible_goal_pose(world, 8.0, "left", "beyond_wall")
    _, s2, lateral2 = route.project(beyond[:2])
    assert s2 > 8.0 and lateral2 > float(route.half_width[k])  # ahead, outside the tube
    m = tmp_path / "m.yaml"
    m.write_text(missions()["nf2_dead_end"].read_text().replace("{type: dead_end, t_s: 8.0}",
                                                               "{type: dead_end, t_s: 8.0, goal: passed}"))
    with pytest.raises(SpecError) as e:
        load_mission(m)
    assert "goal" in str(e.value) and e.value.line is not None


def test_the_authors_recovery_turns_toward_the_coolest_band_within_its_caps_then_asks_for_help():
    from infer_bt.recovery.authors import MAX_ROTATE_TICKS, W_RECOVER, AuthorsRecovery

    r = AuthorsRecovery(base=20.0, yaw_deg=0.0)
    assert r.step(30.0, [0.2, 0.9, 0.8], 0.0) == ("running", (0.0, W_RECOVER))  # the left band is coolest: turn left
    assert r.step(30.0, [0.9, 0.8, 0.1], 5.0) == ("running", (0.0, -W_RECOVER))
    assert r.step(30.0, [0.2, 0.9, 0.8], 31.0) == ("running", (0.0, -W_RECOVER))  # past 30°: back toward the start
    assert r.step(19.0, [0.2, 0.9, 0.8], 10.0)[0] == "done"  # the KL below the base
    r = AuthorsRecovery(base=20.0, yaw_deg=0.0)
    outcomes = [r.step(30.0, [0.2, 0.9, 0.8], 0.0)[0] for _ in range(MAX_ROTATE_TICKS + 2)]
    assert outcomes[:-1] == ["running"] * (MAX_ROTATE_TICKS + 1) and outcomes[-1] == "failed"
    r = AuthorsRecovery(base=20.0, yaw_deg=0.0)
    w = [r.step(kl, [0.9, 0.1, 0.9], 0.0)[1][1] for kl in (30.0, 40.0, 45.0)]  # the middle: their PD rule
    # 0.3 first; then kp·e + kd·(e − e_prev), its sign flipped from the last: −(0.002·10 + 0.002·10), then
    # 0.002·5 + 0.002·(5 − 10) = 0 (the last was negative: kept as it comes)
    assert w[0] == W_RECOVER and w[1] == pytest.approx(-0.04) and w[2] == pytest.approx(0.0)


def test_the_authors_backtrack_replays_the_cached_commands_negated_after_turning_back():
    from infer_bt.recovery.authors import BACKTRACK_STEPS, AuthorsRecovery

    cached = [(0.5, 0.1 * k) for k in range(25)]
    r = AuthorsRecovery(base=20.0, yaw_deg=0.0, cached=cached)
    assert r.step(30.0, [2.0, 2.0, 2.0], 15.0) == ("running", (0.0, -0.3))  # 15° off: turn back first
    assert r.step(30.0, [2.0, 2.0, 2.0], 5.0)[1] == pytest.approx((-0.5, -2.4))  # the newest command, negated
    assert r.step(30.0, [2.0, 2.0, 2.0], 5.0)[1] == pytest.approx((-0.5, -2.3))
    steps = [r.step(30.0, [2.0, 2.0, 2.0], 5.0)[0] for _ in range(BACKTRACK_STEPS)]
    assert steps[-1] == "failed" and steps.count("running") == BACKTRACK_STEPS - 2


def test_the_authors_bands_and_threshold_are_theirs_scaled_and_their_middle_band_cannot_switch():
    import numpy as np

    from infer_bt.ood.authors import EDGES, band_thresholds
    from infer_bt.ood.bins import otsu_masses

    t = band_thresholds()
    assert t == pytest.approx([1500 / (64 * 28), 1500 / (64 * 18), 1500 / (64 * 39)]) and t[1] > 1  # never over
    heat = np.zeros((48, 192), np.float32)
    heat[:, :30] = 1.0  # hot in the leftmost 30 of 192 columns (the left band is 63)
    m = otsu_masses(heat, EDGES)
    assert m == pytest.approx([30 / 63, 0.0, 0.0], abs=1e-9) and round(EDGES[0] * 192) == 63


def test_the_rise_rule_flags_a_rise_of_ten_over_forty_filtered_ticks():
    from infer_bt.ood.alarm import KalmanSmoother, RiseRule

    f, rule = KalmanSmoother(0.01, 100.0, 1.0), RiseRule()
    flags = []
    for t in range(200):
        kl = 20.0 + (200.0 if t >= 100 else 0.0)
        rise, base = rule.update(kl, f.update(kl))
        flags.append(rise > rule.threshold)
    assert not any(flags[:100]) and any(flags[100:]) and base == pytest.approx(20.0 if not flags[-1] else base)
    assert rule.update(20.0, 20.0)[0] == pytest.approx(rule._smoothed[-1] - rule._smoothed[0])


def test_any_detector_runs_with_the_folders_change_channel_or_without_its_own():
    from infer_bt.ood.policy import OODAwarePolicy

    assert OODAwarePolicy.load("default", "vib_kl").alarm.change is None  # the paper's KL, as published
    with_channel = OODAwarePolicy.load("default", "vib_kl+change")
    assert with_channel.alarm.change is not None and with_channel.detector_name == "vib_kl+change"
    assert with_channel.alarm.band.to_dict() == OODAwarePolicy.load("default", "vib_kl").alarm.band.to_dict()
    assert OODAwarePolicy.load("default", "proximity-change").alarm.change is None
    assert OODAwarePolicy.load("default", "proximity").alarm.change is not None


def test_the_authors_detector_comes_calibrated_with_their_constants():
    from infer_bt.ood.authors import band_thresholds
    from infer_bt.ood.policy import OODAwarePolicy

    p = OODAwarePolicy.load("default", "vib_kl_authors")
    assert p.alarm.rise.to_dict() == {"window": 40, "threshold": 10.0, "base_ticks": 10}
    assert p.alarm.smoother.to_dict() == {"q": 0.01, "r": 100.0, "p0": 1.0}
    assert p.alarm.onset is None and p.alarm.change is None and p.bins.measure == "count"
    assert list(p.bins.thresholds) == pytest.approx(list(band_thresholds()))


def test_add_detector_and_the_paper_build_refuse_bad_input_in_one_line(tmp_path, run_cli):
    code, _, err = run_cli("add-detector", "vib_kl_authors", "--model", tmp_path, "--data", tmp_path)
    assert code == 2 and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("build-default", "--model", "paper")
    assert code == 2 and "--out" in err and len(err.strip().splitlines()) == 1


def test_the_authors_tree_without_their_detector_asks_for_help_naming_why():
    h = TreeHarness("infer_authors", "ok*5, ood*3, ok*50")  # scripted perceptions have no base to recover to
    h.run(40)
    assert h.macro_actions == ["authors_recovery"] and h.help_reason is not None


def test_the_authors_tree_turns_toward_the_coolest_band_and_resumes_when_the_kl_is_below_the_base():
    import dataclasses

    from infer_bt.testing import ScriptedPolicy

    class WithBase(ScriptedPolicy):  # the authors' alarm: a base for the recovery (here the band's bound)
        def step(self, obs):
            return dataclasses.replace(super().step(obs), base=self.bound)

    h = TreeHarness("infer_authors", WithBase("ok*5, ood:R*8, ok*60"))
    h.run(60)
    turns = [w for v, w in h.commands if v == 0.0 and w != 0.0]
    assert h.macro_actions == ["authors_recovery"] and turns and all(w == pytest.approx(0.3) for w in turns)
    assert any(e[1] == "recovered" for e in h.events) and h.help_reason is None


def test_eval_set_takes_the_detection_tunable_too():
    from infer_bt.cli.inputs import with_settings
    from infer_bt.mission.schema import load_mission
    from infer_bt.shipped import missions

    m = with_settings(load_mission(missions()["nf2_local_minimum"]), ["n_consecutive=6", "memory_radius_m=0"])
    assert m.detection.n_consecutive == 6 and m.recovery.memory_radius_m == 0


def _eval_json(split="dev", handled=(), false=(), settings=None, detectors=("a", "b"), seeds=2):
    """An eval JSON's runs: for each detector, `seeds` failure runs; `handled`/`false`: (detector, seed) pairs."""
    runs = [{"mission": "m", "tree": "infer", "seed": s, "detector": d,
             "score": {"type": "dead_end", "handled": (d, s) in handled, "false_detections": int((d, s) in false)}}
            for d in detectors for s in range(seeds)]
    return {"split": split, "runs": runs, **({"settings": settings} if settings is not None else {})}


def test_tune_detection_picks_by_the_rule_and_refuses_test_runs():
    from infer_bt.evaluation.detection_tuning import TuningError, choose

    sweep = {3: [("n3", _eval_json(handled={("a", 0), ("a", 1), ("b", 0)}, false={("a", 1)}))],
             4: [("n4", _eval_json(handled={("a", 0), ("b", 0)}))],
             6: [("n6", _eval_json(handled={("b", 0)}))]}
    a, b = choose(sweep)
    assert a.by_value[3] == (2, 1, 2) and a.score(3) == 1 == a.score(4) and a.chosen == 4  # a tie goes to 4
    assert b.chosen == 4 and choose(sweep, prefer=3)[1].chosen == 3
    sweep[6] = [("n6", _eval_json(handled={("b", 0), ("b", 1)}))]
    assert choose(sweep)[1].chosen == 6
    nominal = _eval_json(false={("b", 0), ("b", 1)})  # nominal runs: handled when completed; b's false alarms count
    for r in nominal["runs"]:
        r["score"] = {**r["score"], "type": None, "handled": r["detector"] == "a"}
    with_nominal = {v: [*f, (f"{f[0][0]}n", nominal if v == 6 else _eval_json())] for v, f in sweep.items()}
    for v in (3, 4):
        for r in with_nominal[v][1][1]["runs"]:
            r["score"] = {**r["score"], "type": None, "handled": True}
    a, b = choose(with_nominal)
    assert b.by_value[6] == (2, 2, 4) and b.chosen == 4 and a.by_value[6][2] == 4
    for bad, why in ((_eval_json(split="test"), "dev seeds only"), (_eval_json(seeds=3), "differ"),
                     (_eval_json(settings=["n_consecutive=5"]), "not 6")):
        with pytest.raises(TuningError, match=why):
            choose({**sweep, 6: [("n6", bad)]})


def test_a_detector_swapped_in_brings_its_tuned_parameters_and_set_still_wins(tmp_path):
    import shutil

    from infer_bt.cli.inputs import with_detector, with_settings
    from infer_bt.mission.schema import load_mission
    from infer_bt.ood.model_folder import policy_folder, read_calibration
    from infer_bt.shipped import missions
    from infer_bt.training.calibrate import record_tree_parameters

    folder = tmp_path / "model"
    shutil.copytree(policy_folder("default"), folder)
    record_tree_parameters(folder, {"patch": {"n_consecutive": 7}}, "a test")
    assert read_calibration(folder)["tree_parameters"]["patch"] == {"n_consecutive": 7}
    m = load_mission(missions()["nf2_dead_end"]).model_copy(update={"policy": str(folder)})
    own = m.detection.n_consecutive
    assert with_detector(m, "patch").detection.n_consecutive == 7
    assert with_detector(m, "patch-change").detection.n_consecutive == 7  # a variant takes its detector's values
    assert with_detector(m, "vib_kl").detection.n_consecutive == own  # nothing tuned for it: the mission's
    assert with_detector(m).detection.n_consecutive == own  # the mission's own detector: the mission's values
    assert with_settings(with_detector(m, "patch"), ["n_consecutive=5"]).detection.n_consecutive == 5


@pytest.mark.parametrize("params,field", [({"patch": {"n_consecutive": 0}}, "tree_parameters.patch.n_consecutive"),
                                          ({"patch": {"k_clear": 3}}, "tree_parameters.patch")])
def test_band_json_tree_parameters_are_checked(params, field):
    from infer_bt.ood.calibration_file import check_calibration
    from infer_bt.ood.model_folder import policy_folder, read_calibration

    cal = {**read_calibration(policy_folder("default")), "tree_parameters": params}
    with pytest.raises(ValueError, match=field):
        check_calibration(cal)


def test_tune_detection_cli_writes_the_folder_and_refuses_bad_input_in_one_line(tmp_path, run_cli):
    import json
    import shutil

    from infer_bt.ood.model_folder import policy_folder, read_calibration

    for v, h in ((3, {("a", 0)}), (6, {("a", 0), ("a", 1)})):
        (tmp_path / f"n{v}.json").write_text(json.dumps(_eval_json(handled=h, settings=[f"n_consecutive={v}"])))
    (tmp_path / "t.json").write_text(json.dumps(_eval_json(split="test")))
    folder = tmp_path / "model"
    shutil.copytree(policy_folder("default"), folder)
    code, out, _ = run_cli("tune-detection", f"3={tmp_path / 'n3.json'}", f"6={tmp_path / 'n6.json'}", "--write", folder)
    assert code == 0 and read_calibration(folder)["tree_parameters"]["a"] == {"n_consecutive": 6}
    assert "dev seeds 0-1 of m" in read_calibration(folder)["tree_parameters_tuned_on"]
    for args in ((f"3={tmp_path / 't.json'}", f"6={tmp_path / 'n6.json'}"), ("x=y",),
                 (f"3={tmp_path / 'none.json'}", f"6={tmp_path / 'n6.json'}")):
        code, _, err = run_cli("tune-detection", *args)
        assert code == 2 and len(err.strip().splitlines()) == 1


def test_the_shipped_tuned_parameters_are_the_recipes_and_eval_takes_them():
    import json

    from infer_bt.build_default import RECIPE
    from infer_bt.cli.inputs import with_detector
    from infer_bt.mission.schema import load_mission
    from infer_bt.ood.model_folder import ASSETS, read_calibration
    from infer_bt.shipped import missions

    cal = read_calibration(ASSETS / "default")
    assert cal["tree_parameters"] == RECIPE["tree_parameters"]["values"]
    assert cal["tree_parameters_tuned_on"] == RECIPE["tree_parameters"]["tuned_on"]
    assert json.loads((ASSETS / "default" / "RECIPE.json").read_text())["tree_parameters"] == RECIPE["tree_parameters"]
    m = load_mission(missions()["nf2_dead_end"])
    for name, params in cal["tree_parameters"].items():
        assert with_detector(m, name).detection.n_consecutive == params["n_consecutive"]
