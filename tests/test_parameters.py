"""One source of tree parameters: the tree file's ``parameters:`` are the defaults, a mission overrides only what it
sets (and only what its tree declares), and `infer-bt params` says where each value came from."""

import json
import math
from pathlib import Path

import numpy as np

from infer_bt.mission.runner import MissionRunner, mission_tree
from infer_bt.mission.schema import load_mission
from infer_bt.testing import ScriptedPolicy

ROOT = Path(__file__).resolve().parents[1]
MISSION = """name: straight
tree: {tree}
world:
  segments:
    - {{kind: corridor, length_m: 30, turns: 0, pedestrians_per_100m: 0}}
legs:
  - {{name: a, end_m: 20, time_budget_s: 60}}
{extra}"""


def largest_turn(tmp_path, rotate_deg_in_tree: float, extra: str = "") -> float:
    tree = tmp_path / f"infer_{rotate_deg_in_tree:g}.yaml"
    tree.write_text((ROOT / "trees/infer.yaml").read_text().replace("rotate_deg: 45.0", f"rotate_deg: {rotate_deg_in_tree}"))
    m = tmp_path / f"m_{rotate_deg_in_tree:g}.yaml"
    m.write_text(MISSION.format(tree=tree, extra=extra))
    runner = MissionRunner(load_mission(m), policy=ScriptedPolicy("ok*20, ood:R*3, ok*400"), render=False)
    rec = runner.run()
    assert [e["detail"] for e in rec.events if e["kind"] == "recovery_action"] == ["rotate_left"]
    return math.degrees(max(abs(p[2]) for p in rec.track["pose"]))


def test_editing_a_tree_default_changes_a_run_of_a_mission_that_does_not_set_it(tmp_path):
    assert largest_turn(tmp_path, 45.0) == np.float64(largest_turn(tmp_path, 45.0))  # the same run twice
    assert abs(largest_turn(tmp_path, 45.0) - 45.0) < 3.0
    assert abs(largest_turn(tmp_path, 20.0) - 20.0) < 3.0


def test_a_mission_value_overrides_the_tree_default(tmp_path):
    assert abs(largest_turn(tmp_path, 20.0, "recovery: {rotate_deg: 35}\n") - 35.0) < 3.0


def test_params_names_the_source_of_each_value(run_cli):
    code, out, _ = run_cli("params", "campus_300m", "--json")
    assert code == 0
    p = json.loads(out)["parameters"]
    assert p["n_consecutive"]["source"] == "mission" and p["n_consecutive"]["value"] == 4
    assert p["n_consecutive"]["file"].endswith("campus_300m.yaml") and p["n_consecutive"]["line"] > 1
    assert p["rotate_deg"]["source"] == "tree" and p["rotate_deg"]["file"].endswith("infer.yaml")


def test_another_tree_takes_only_the_overrides_it_declares(tmp_path):
    m = tmp_path / "m.yaml"
    m.write_text(MISSION.format(tree="infer", extra="recovery: {wait_s: 2.0}\ndetection: {n_consecutive: 5}\n"))
    mission = load_mission(m)
    own, dropped = mission_tree(mission)
    assert own.effective["wait_s"].value == 2.0 and dropped == []
    other, dropped = mission_tree(mission, "il_only")
    assert dropped == ["wait_s"] and other.effective["n_consecutive"].value == 5


def test_node_constructors_have_no_defaults_that_a_tree_sets():
    """A parameter a built-in tree passes as $name has no constructor default that could disagree with it (only an
    'off' default: None or False, the behaviour without the feature)."""
    from infer_bt.bt.loader import find_tree, read_tree
    from infer_bt.bt.palette import PALETTE

    for name in ("infer", "infer_blind", "il_only"):
        src = read_tree(find_tree(name))
        for bt in src.bt_index.values():
            for el in bt.iter():
                nt = PALETTE.get(el.tag)
                for k, v in el.attrib.items():
                    if nt is not None and v.startswith("$") and k in nt.params:
                        p = nt.params[k]
                        assert p.required or p.default in (None, False), f"{el.tag}.{k} has a default of its own"


def test_a_mission_can_set_every_parameter_of_the_built_in_trees():
    """Each parameter a built-in tree declares is a `recovery:` (or `detection:`) key a mission, and `eval --set`, can
    override — a parameter the schema lacks would be refused as an unknown key."""
    from infer_bt.bt.loader import find_tree, read_tree
    from infer_bt.mission.schema import DetectionSpec, RecoverySpec

    settable = set(RecoverySpec.model_fields) | set(DetectionSpec.model_fields)
    for name in ("infer", "infer_blind", "il_only"):
        missing = set(read_tree(find_tree(name)).parameters) - settable
        assert not missing, f"{name}: {sorted(missing)}"
