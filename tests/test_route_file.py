"""A route file: waypoints in the robot's odometry frame, which a mission's legs follow on any robot (the simulated
one too, through the same code path), and bad input at its line."""

import pytest

from infer_bt.mission.route_file import read_route_file
from infer_bt.mission.runner import MissionRunner, check_route
from infer_bt.mission.schema import load_mission
from infer_bt.specfile import SpecError
from infer_bt.testing import ScriptedPolicy

MISSION = """name: straight
world:
  segments:
    - {{kind: corridor, length_m: 30, turns: 0, pedestrians_per_100m: 0, clutter_per_10m: 0}}
legs:
  - {{name: a, end_m: {end}, time_budget_s: 60}}
route: {route}
"""


def test_a_mission_follows_its_route_file_on_the_simulated_robot(tmp_path, run_cli):
    (tmp_path / "route.yaml").write_text("frame: odom\nhalf_width_m: 1.0\nwaypoints:\n  - [0, 0]\n  - [12, 0]\n")
    m = tmp_path / "m.yaml"
    m.write_text(MISSION.format(end=10, route="route.yaml"))  # relative to the mission file
    mission = load_mission(m)
    runner = MissionRunner(mission, policy=ScriptedPolicy("ok*400"), render=False)
    assert runner.route.length == pytest.approx(12.0) and runner.ends_m == [10.0]
    rec = runner.run()
    assert rec.outcome == "completed" and 9.0 <= rec.track["pose"][-1][0] <= 11.5
    assert run_cli("validate", m)[0] == 0


def test_csv_waypoints(tmp_path):
    (tmp_path / "r.csv").write_text("x,y\n0,0\n10,0\n10,5\n")
    route = read_route_file(tmp_path / "r.csv")
    assert route.length == pytest.approx(15.0)
    assert route.pose_at(12.5)[:2] == pytest.approx([10.0, 2.5])


@pytest.mark.parametrize("text,name,line,field", [
    ("waypoints:\n  - [0, 0]\n  - [1, nan]\n", "r.yaml", 3, "waypoints.1"),
    ("waypoints:\n  - [0, 0]\n  - [0, 0]\n", "r.yaml", 3, "waypoints.1"),
    ("waypoints: [[0, 0]]\n", "r.yaml", 1, "waypoints"),
    ("frame: map\nwaypoints: [[0, 0], [1, 0]]\n", "r.yaml", 1, "frame"),
    ("half_width_m: true\nwaypoints: [[0, 0], [1, 0]]\n", "r.yaml", 1, "half_width_m"),
    ("x,y\n0,0\n1,abc\n", "r.csv", 3, "x,y"),
])
def test_a_bad_route_file_names_its_line(tmp_path, text, name, line, field):
    (tmp_path / name).write_text(text)
    with pytest.raises(SpecError) as e:
        read_route_file(tmp_path / name)
    assert e.value.line == line and e.value.field == field


def test_a_missing_route_file_or_a_leg_past_its_end_is_bad_input_at_the_mission(tmp_path):
    m = tmp_path / "m.yaml"
    m.write_text(MISSION.format(end=10, route="nowhere.yaml"))
    with pytest.raises(SpecError) as e:
        check_route(load_mission(m))
    assert e.value.line == 7 and e.value.field == "route"
    (tmp_path / "short.csv").write_text("0,0\n5,0\n")
    m.write_text(MISSION.format(end=10, route="short.csv"))
    with pytest.raises(SpecError, match="past the route file's end") as e:
        check_route(load_mission(m))
    assert e.value.field == "legs.0"


def test_a_route_file_carries_its_goal_views(tmp_path):
    import cv2
    import numpy as np

    from infer_bt.mission.route_file import goal_views_between, goal_views_folder, read_goal_views

    views = tmp_path / "views"
    views.mkdir()
    rows = ["s_m,left,middle,right"]
    for i, s in enumerate((2.0, 4.0, 6.0)):
        for cam in ("l", "m", "r"):
            cv2.imwrite(str(views / f"{i}_{cam}.png"), np.full((6, 8, 3), 10 * i, np.uint8))
        rows.append(f"{s},{i}_l.png,{i}_m.png,{i}_r.png")
    (views / "views.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "route.yaml").write_text("waypoints: [[0, 0], [8, 0]]\ngoal_views: views\n")
    images, s = read_goal_views(goal_views_folder(tmp_path / "route.yaml"))
    assert images.shape == (3, 3, 6, 8, 3) and s.tolist() == [2.0, 4.0, 6.0] and images[2].max() == 20
    imgs, dist = goal_views_between(images, s)(2.0, 2.0, 6.0)
    assert dist.tolist() == [4.0, 6.0] and len(imgs) == 2
    (views / "views.csv").write_text("s_m,left,middle,right\n2.0,0_l.png,0_m.png,missing.png\n")
    with pytest.raises(SpecError) as e:
        read_goal_views(views)
    assert e.value.line == 2 and e.value.field == "missing.png"
