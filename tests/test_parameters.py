"""One source of tree parameters: the tree file's ``parameters:`` are the defaults, a mission overrides only what it
sets (and only what its tree declares), and `infer-bt params` says where each value came from."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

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
    tree.write_text((ROOT / "trees/infer.yaml").read_text().replace("  - rotate_deg  ", f"  - rotate_deg: {rotate_deg_in_tree}"))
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


def test_each_tunable_has_one_range_everywhere():
    """The mission schema, `eval --set` (both RecoverySpec) and every node parameter a tunable feeds check the one
    declaration's range: a value just past it is refused by each."""
    import pydantic
    from pydantic import TypeAdapter

    from infer_bt.bt.palette import PALETTE
    from infer_bt.mission.schema import DetectionSpec, RecoverySpec
    from infer_bt.tree_parameters import PARAMETERS

    fed = {}
    for nt in PALETTE.values():
        for k, prm in nt.params.items():
            if prm.tunable is not None:
                fed.setdefault(prm.tunable.name, []).append((nt.tag, k, prm))
    assert set(fed) <= set(PARAMETERS) and "t_max_tries" in fed and "guard_clearance_m" in fed
    for name, decl in PARAMETERS.items():
        spec = DetectionSpec if decl.section == "detection" else RecoverySpec
        if decl.type is bool:
            continue
        bad = decl.le + 1 if decl.le is not None else decl.lt
        with pytest.raises(pydantic.ValidationError):
            spec.model_validate({name: bad})
        spec.model_validate({name: decl.default})
        for _tag, _k, prm in fed.get(name, []):
            assert prm.tunable is decl
            with pytest.raises(pydantic.ValidationError):
                TypeAdapter(decl.annotated).validate_python(bad)


def test_a_parameter_is_declared_once():
    """grep finds one declaration per tunable: no other module of the package gives one of them a range (node
    parameters and the schema name the declaration, `tunable("name")`)."""
    import re

    from infer_bt.tree_parameters import PARAMETERS

    package = ROOT / "infer_bt"
    for f in package.rglob("*.py"):
        if f.name == "tree_parameters.py":
            continue
        text = f.read_text()
        for name in PARAMETERS:
            assert not re.search(rf"\b{name}\b\s*:[^\n]*Field\([^)\n]*\b(ge|gt|le|lt)=", text), f"{f}: {name}"


def test_a_node_left_without_a_parameter_follows_the_tree_then_the_declaration(tmp_path):
    """`RotateLeft` alone in a tree that exposes rotate_deg turns by the mission's value; in an XML tree (every
    tunable exposed) by the declared default, 45 degrees."""
    from infer_bt.tree_parameters import PARAMETERS

    tree = tmp_path / "bare.yaml"
    tree.write_text((ROOT / "trees/infer_blind.yaml").read_text().replace(
        "                                  - RotateLeft: {clearance_m: 0.0}    # no guard: the paper's macro-actions\n"
        "                                  - RotateRight: {clearance_m: 0.0}\n"
        "                                  - Backtrack: {clearance_m: 0.0}\n",
        "                                  - RotateLeft\n").replace("RandomChoice", "Sequence"))
    m = tmp_path / "m.yaml"
    for extra, want in (("recovery: {rotate_deg: 30}\n", 30.0), ("", PARAMETERS["rotate_deg"].default)):
        m.write_text(MISSION.format(tree=tree, extra=extra))
        runner = MissionRunner(load_mission(m), policy=ScriptedPolicy("ok*20, ood:R*3, ok*400"), render=False)
        rec = runner.run()
        assert abs(math.degrees(max(abs(p[2]) for p in rec.track["pose"])) - want) < 3.0


def test_a_tree_value_outside_the_declared_range_is_refused_at_its_line(tmp_path):
    from infer_bt.bt.tree_source import read_tree
    from infer_bt.specfile import SpecError

    tree = tmp_path / "t.yaml"
    tree.write_text("name: t\nparameters:\n  t_max_tries: 50\nroot: GetHelp\n")
    with pytest.raises(SpecError) as e:
        read_tree(tree)
    assert e.value.line == 3 and "t_max_tries" in str(e.value) and "1 <= x <= 20" in str(e.value)
    tree.write_text("name: t\nparameters:\n  - t_max_trys\nroot: GetHelp\n")
    with pytest.raises(SpecError, match="did you mean 't_max_tries'"):
        read_tree(tree)


def test_nodes_md_gives_each_fed_parameter_its_declared_range():
    from infer_bt.bt.palette import palette_markdown
    from infer_bt.tree_parameters import PARAMETERS

    md = palette_markdown()
    for name in ("t_max_tries", "guard_clearance_m", "rotate_deg"):
        assert f"{PARAMETERS[name].range_text()}; `${name}`" in md
