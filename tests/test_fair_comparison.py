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
