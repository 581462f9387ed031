"""The command line: contracts for exit codes, error lines, the run summary and the trace."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "infer_bt.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd)


GOOD = """name: t
world:
  segments:
    - {kind: corridor, length_m: 20}
legs:
  - {name: a, end_m: 15, time_budget_s: 60}
"""


@pytest.mark.parametrize(
    "text,line,field",
    [
        (GOOD.replace("name: t", "name: t\nspeed: 3"), 2, "speed"),                          # unknown key
        (GOOD.replace("length_m: 20", "length_m: long"), 4, "world.segments.0.length_m"),  # wrong type
        (GOOD.replace("kind: corridor", "kind: tunnel"), 4, "world.segments.0.kind"),      # bad enum
        ("name: t\nworld:\n  segments:\n    - {kind: corridor, length_m: 20}\n", None, "legs"),  # missing legs
        (GOOD.replace("end_m: 15", "end_m: 50"), 5, "legs"),                                # leg beyond the world
        (GOOD + "failures:\n  - {type: dead_end}\n", 8, "failures.0"),                     # no trigger
        (GOOD.replace("legs:", "legs: [\n"), None, None),                                  # YAML syntax
    ],
)
def test_bad_mission_is_one_line_with_file_line_field_and_exit_2(tmp_path, text, line, field):
    p = tmp_path / "m.yaml"
    p.write_text(text)
    r = cli("validate", p)
    assert r.returncode == 2
    msg = r.stderr.strip()
    assert len(msg.splitlines()) == 1 and "Traceback" not in msg
    assert msg.startswith(f"{p}:")
    if line is not None:
        assert msg.startswith(f"{p}:{line}:")
    if field is not None:
        assert f" {field}:" in msg


def test_shipped_missions_validate():
    shipped = sorted((ROOT / "missions").glob("*.yaml"))
    r = cli("validate", *shipped)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(": ok") == len(shipped) == 10
    trees = sorted((ROOT / "trees").glob("*.yaml"))
    r = cli("validate", *trees)
    assert r.returncode == 0 and r.stdout.count(": ok") == len(trees) == 5, r.stderr


def test_schema_is_json_schema():
    r = cli("schema")
    s = json.loads(r.stdout)
    assert s["title"] == "MissionSpec" and "legs" in s["properties"]


def test_run_writes_the_summary_contract_and_trace(tmp_path):
    m = tmp_path / "m.yaml"
    m.write_text(GOOD + "failures:\n  - {type: dead_end, t_s: 3.0}\n")
    r = cli("run", m, "--driver", "expert", "--json", tmp_path / "s.json", "--trace", tmp_path / "t.jsonl", "--quiet")
    assert r.returncode == 0, r.stderr  # a collision is still a finished run
    s = json.loads((tmp_path / "s.json").read_text())
    for key in ("mission", "tree", "seed", "policy", "outcome", "reason", "legs", "failures", "events",
                "first_detection_s", "recovered_s", "help_s", "distance_m", "sim_time_s", "wall_time_s", "ticks", "detector", "step_ms"):
        assert key in s
    assert s["outcome"] == "collision" and "barrier" in s["reason"]
    assert s["failures"][0]["type"] == "dead_end" and s["failures"][0]["t_s"] == 3.0
    rows = [json.loads(x) for x in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert len(rows) == s["ticks"] and rows[0]["tick"] == 1
    assert {"tick", "t_s", "pose", "cmd", "kl", "bound", "ood", "bin_scores", "bin_ood", "active"} <= rows[0].keys()


def test_same_seed_same_summary(tmp_path):
    outs = []
    for i in range(2):
        cli("run", ROOT / "missions/nf3_dynamic_obstacle.yaml", "--json", tmp_path / f"{i}.json", "--quiet")
        s = json.loads((tmp_path / f"{i}.json").read_text())
        s.pop("wall_time_s"), s.pop("step_ms")
        outs.append(s)
    assert outs[0] == outs[1] and outs[0]["outcome"] == "completed"


def test_preview_writes_a_png(tmp_path):
    r = cli("preview", "park", "--out", tmp_path / "p.png", "--at-m", "10")
    assert r.returncode == 0, r.stderr
    import cv2

    img = cv2.imread(str(tmp_path / "p.png"))
    assert img.shape == (576, 768, 3)


def test_unknown_builtin_or_missing_file_is_bad_input(tmp_path):
    r = cli("preview", "nowhere", "--out", tmp_path / "p.png")
    assert r.returncode == 2 and "nowhere" in r.stderr


def test_tree_run_detects_a_blackout_and_asks_for_help_with_a_reason(tmp_path):
    r = cli("run", ROOT / "missions/nf1_sensor_failure.yaml", "--tree", "infer", "--json", tmp_path / "s.json",
            "--trace", tmp_path / "t.jsonl", "--quiet")
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["tree"] == "infer" and s["policy"] == "default" and s["outcome"] == "help_requested"
    assert s["first_detection_s"] >= s["failures"][0]["t_s"] and s["help_s"] > s["first_detection_s"]
    assert "1 recovery attempt (backtrack)" in s["reason"] and "bound" in s["reason"] and "no single side" in s["reason"]
    assert "moves with the robot" in s["reason"]  # still OOD everywhere after backing off: no more attempts
    assert [e["kind"] for e in s["events"]].count("recovery_action") == 1
    rows = [json.loads(x) for x in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert len(rows) == s["ticks"]
    assert all(r["kl"] is not None and r["bound"] is not None for r in rows)
    before = [r["ood"] for r in rows if r["t_s"] < s["failures"][0]["t_s"]]
    assert sum(before) <= 3 and not any(all(before[i : i + 3]) for i in range(len(before) - 2))  # nothing debounced
    assert all(e["t_s"] >= s["failures"][0]["t_s"] for e in s["events"] if e["kind"] == "ood_detected")
    assert {r["active"] for r in rows} >= {"FollowPolicy", "Backtrack", "Recheck", "GetHelp"}
    assert all(-0.5 <= r["cmd"][0] <= 1.0 and abs(r["cmd"][1]) <= 1.5 for r in rows)


def test_il_only_drives_into_the_dead_end(tmp_path):
    r = cli("run", ROOT / "missions/nf2_dead_end.yaml", "--tree", "il_only", "--json", tmp_path / "s.json", "--quiet")
    s = json.loads((tmp_path / "s.json").read_text())
    assert r.returncode == 0 and s["outcome"] == "collision" and "barrier" in s["reason"] and s["first_detection_s"] is None


ROT = "angle_deg: 30, rate: 1.0, advance_m: 0, advance_speed: 0.5, turn_back: false, pass_m: 0"
TREE = """name: t
root:
  Sequence:
    memory: false
    children:
      - Perceive: {window: 3}
      - RotateLeft: {angle_deg: 30, rate: 1.0, advance_m: 0, advance_speed: 0.5, turn_back: false, pass_m: 0}
"""


@pytest.mark.parametrize(
    "text,line,field",
    [
        (TREE.replace("RotateLeft", "RotateLefty"), 7, "Sequence/RotateLefty"),                 # unknown node type
        (TREE.replace("angle_deg: 30", "angle: 30"), 7, "Sequence/RotateLeft.angle"),           # unknown parameter
        (TREE.replace("angle_deg: 30", "angle_deg: wide"), 7, "Sequence/RotateLeft.angle_deg"), # wrong type
        (TREE.replace("angle_deg: 30", "angle_deg: $turn"), 7, "Sequence/RotateLeft.angle_deg"),# unknown $parameter
        (TREE.replace("      - RotateLeft: {" + ROT + "}", "      - Retry: {child: {Perceive: {window: 3}}}"), 7,
         "Sequence/Retry.num_failures"),
        (TREE.replace("      - RotateLeft: {" + ROT + "}", "      - Inverter"), 7, "Sequence/Inverter"),  # no child
        (TREE.replace("{window: 3}\n", "{window: 3, children: [FollowPolicy]}\n"), 6, "Sequence/Perceive"),
        (TREE.replace("root:", "roots:"), 2, "roots"),                                           # unknown key
        (TREE.replace("memory: false", "memory: [false"), None, None),                           # YAML syntax
    ],
)
def test_bad_tree_is_one_line_with_file_line_node_and_exit_2(tmp_path, text, line, field):
    p = tmp_path / "t.yaml"
    p.write_text(text)
    r = cli("validate", p)
    assert r.returncode == 2, r.stdout
    msg = r.stderr.strip()
    assert len(msg.splitlines()) == 1 and "Traceback" not in msg
    assert msg.startswith(f"{p}:{line}:" if line else f"{p}:")
    if field:
        assert f" {field}:" in msg


def test_bad_xml_tree_names_its_line(tmp_path):
    p = tmp_path / "t.xml"
    p.write_text('<root BTCPP_format="4" main_tree_to_execute="Main">\n  <BehaviorTree ID="Main">\n'
                 '    <ReactiveSequence>\n      <Perceive window="3"/>\n'
                 '      <Rotate angle_deg="30" rate="1.0" advance_m="0" advance_speed="0.5" turn_back="false" pass_m="0"/>\n'
                 '    </ReactiveSequence>\n'
                 '  </BehaviorTree>\n</root>\n')
    r = cli("validate", p)
    assert r.returncode == 2 and r.stderr.strip().startswith(f"{p}:5: Main/ReactiveSequence/Rotate: unknown node type 'Rotate'")
    p.write_text(p.read_text().replace("<Rotate ", "<RotateLeft "))
    r = cli("validate", p)
    assert r.returncode == 0, r.stderr


def test_mission_run_with_an_unknown_tree_is_bad_input(tmp_path):
    r = cli("run", ROOT / "missions/nf1_sensor_failure.yaml", "--tree", "nope", "--quiet")
    assert r.returncode == 2 and "no tree named 'nope'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_nodes_reference_is_current():
    r = cli("nodes", "--markdown")
    assert r.returncode == 0 and r.stdout == (ROOT / "docs/nodes.md").read_text()


def test_mission_detection_must_match_the_calibration(tmp_path):
    m = tmp_path / "m.yaml"
    m.write_text(GOOD + "detection:\n  alpha: 0.1\n")
    r = cli("run", m, "--quiet")
    assert r.returncode == 2 and r.stderr.strip().startswith(f"{m}:8: detection.alpha: the policy's band is calibrated at alpha=0.05")
    m.write_text(GOOD + "detection:\n  alpha: 0.05\n  chunk: 100\n")
    assert cli("run", m, "--quiet").returncode == 0
    m.write_text(GOOD + "detection:\n  n_consecutive: 2\n")  # the shipped band counts alarms of 3 ticks
    for command in ("run", "validate"):  # validate reads the policy's band.json too
        r = cli(command, m, *(("--quiet",) if command == "run" else ()))
        assert r.returncode == 2 and r.stderr.strip().startswith(f"{m}:8: detection.n_consecutive: the policy's band "
                                                                 "is calibrated for alarms of 3 consecutive ticks")


def test_a_mission_naming_a_missing_model_is_bad_input(tmp_path):
    m = tmp_path / "m.yaml"
    m.write_text(GOOD + "policy: nope\n")
    for command in ("run", "validate"):
        r = cli(command, m, *(("--quiet",) if command == "run" else ()))
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
        assert ": policy: no model 'nope'" in r.stderr and "policy.pt and band.json" in r.stderr


@pytest.mark.parametrize("option,value", [("--head", "dense"), ("--downsample", "3")])
def test_train_proximity_rejects_an_unknown_head_or_downsample_before_rendering(tmp_path, option, value):
    r = cli("train-proximity", "--out", tmp_path / "m", option, value)
    assert r.returncode == 2 and option in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "m").exists()


def test_eval_compares_detectors_through_the_same_tree(tmp_path):
    r = cli("eval", "nf2_dead_end", "--trees", "infer", "--detector", "proximity,vib_kl", "--seeds", "1",
            "--json", tmp_path / "e.json")
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "e.json").read_text())
    rows = {row["detector"]: row for row in d["table"]}
    assert set(rows) == {"proximity", "vib_kl"} and all(row["step_ms"] > 0 for row in rows.values())
    assert {run["detector"] for run in d["runs"]} == {"proximity", "vib_kl"}
    # the shipped detector sees the barrier and asks for help; the paper's KL does not move for it
    assert rows["proximity"]["outcomes"] == {"help_requested": 1} and rows["vib_kl"]["det_sr"] == 0.0
    assert "vib_kl" in r.stdout and "step (ms)" in r.stdout


def test_every_subpackage_is_in_the_wheel():
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "infer_bt").rglob("__init__.py")}
    assert found - {"infer_bt.trees", "infer_bt.missions"} <= listed, found - listed


def test_eval_set_is_checked_like_a_missions_recovery_section():
    for arg, says in (("nope=1", "--set nope: Extra inputs are not permitted"),
                      ("memory_radius_m=abc", "--set memory_radius_m: Input should be a valid number"),
                      ("guard_clearance_m", "--set guard_clearance_m: give KEY=VALUE")):
        r = cli("eval", "nf1_sensor_failure", "--seeds", "1", "--trees", "infer", "--set", arg)
        assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_eval_set_overrides_the_missions_recovery_section():
    from infer_bt.cli.inputs import with_settings as _with_settings
    from infer_bt.mission.runner import mission_tree
    from infer_bt.mission.schema import load_mission

    mission = _with_settings(load_mission(ROOT / "missions/campus_300m.yaml"), ["memory_radius_m=0", "heat_filter=0.8"])
    src, _ = mission_tree(mission)
    assert src.effective["memory_radius_m"].value == 0 and src.effective["heat_filter"].value == 0.8
    assert mission.detection.n_consecutive == 4  # the rest of the mission is as it was
