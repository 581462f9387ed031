"""Bad input of every kind the fuzz of mission, tree and XML files found: one line naming file, line and field, and
exit 2 — never a traceback, a hang, or a run that silently ignores what it was given."""

import json
import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSION = (ROOT / "missions/nf2_dead_end.yaml").read_text()
TREE = (ROOT / "trees/il_only.yaml").read_text()


def one_line(code, err, path, line=None, field=None):
    """The contract: exit 2 and exactly one stderr line ``path[:line]: [field: ]message``."""
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    head = f"{path}:{line}:" if line else f"{path}"
    assert lines[0].startswith(head), lines[0]
    if field:
        assert f" {field}: " in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("data,line,what", [
    (b"\xff\xfe" + "name: x\n".encode("utf-16-le"), 1, "UTF-16"),
    (b"name: t\nseed: \xe9\n", 2, "not UTF-8"),
    (b"name: t\x00\n", 1, "NUL"),
    (bytes(range(256)), None, ""),
])
def test_files_that_are_not_utf8_text(tmp_path, run_cli, data, line, what):
    p = tmp_path / "m.yaml"
    p.write_bytes(data)
    msg = one_line(*run_cli("validate", p)[::2], p, line)
    assert what in msg


@pytest.mark.parametrize("text,line,what", [
    ("a: &x [*x]\n", 1, "recursive alias"),
    ("a: " + "[" * 1000 + "]" * 1000 + "\n", 1, "nested deeper"),
    ("a: &a [1,1,1,1,1,1,1,1,1]\n" + "".join(f"{c}: &{c} [*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p},*{p}]\n"
                                             for p, c in zip("abcdefgh", "bcdefghi")), None, "expand"),
    ("name: t\nname: u\n", 2, "given twice"),
])
def test_yaml_that_would_recurse_explode_or_hide_a_key(tmp_path, run_cli, text, line, what):
    p = tmp_path / "m.yaml"
    p.write_text(text)
    msg = one_line(*run_cli("validate", p)[::2], p, line)
    assert what in msg


def test_markup_and_emoji_codes_in_messages_print_literally(tmp_path, run_cli):
    folder = tmp_path / "[red"
    folder.mkdir()
    p = folder / "m.yaml"
    p.write_text(MISSION.replace("seed: 0", "seed: 0\n'[/]': 1\n':100:': 2"))
    msg = one_line(*run_cli("validate", p)[::2], p, 5, "[/]")
    assert "unknown field" in msg


@pytest.mark.parametrize("old,new,line,field", [
    ("seed: 0", "seed: -1", 4, "seed"),
    ("time_budget_s: 90", "time_budget_s: .inf", 14, "legs.0.time_budget_s"),
    ("end_m: 25", "end_m: .nan", 14, "legs.0.end_m"),
    ("{type: dead_end, t_s: 8.0}", "{type: dead_end, t_s: .nan}", 16, "failures.0.t_s"),
    ("{type: dead_end, t_s: 8.0}", "{type: dead_end, at_m: 0}", 15, "failures"),
    ("n_consecutive: 4", "n_consecutive: 0", 12, "detection.n_consecutive"),
    ("n_consecutive: 4", "n_consecutive: 4\nrecovery: {backtrack_speed: 1.0e-9}", 13, "recovery.backtrack_speed"),
    ("n_consecutive: 4", "n_consecutive: 12", 12, "detection.n_consecutive"),  # longer than the change channel holds
    ("tree: infer", "tree: no_such_tree_xyz", 5, "tree"),
    ("policy: default", "policy: /nowhere/model", 6, "policy"),
])
def test_mission_values_out_of_range_or_unknown(tmp_path, run_cli, old, new, line, field):
    p = tmp_path / "m.yaml"
    assert old in MISSION
    p.write_text(MISSION.replace(old, new))
    one_line(*run_cli("validate", p)[::2], p, line, field)
    code, _, err = run_cli("run", p, "--quiet")  # validate and run agree
    one_line(code, err, p, line, field)


def test_a_mission_key_its_tree_does_not_declare(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("tree: infer", "tree: il_only").replace("n_consecutive: 4", "n_consecutive: 4\nrecovery:\n  wait_s: 3"))
    msg = one_line(*run_cli("validate", p)[::2], p, 14, "recovery.wait_s")
    assert "il_only" in msg and "no parameter 'wait_s'" in msg


def test_a_mission_value_the_tree_cannot_use_names_the_mission_line(tmp_path, run_cli):
    p = tmp_path / "m.yaml"  # in range on its own, but the sidestep's pass needs the turn back
    p.write_text(MISSION.replace("n_consecutive: 4", "n_consecutive: 4\nrecovery:\n  turn_back: false"))
    msg = one_line(*run_cli("validate", p)[::2], p, 14, "recovery.turn_back")
    assert "RotateLeft cannot use this value" in msg and "turn_back" in msg


@pytest.mark.parametrize("old,new,line,field", [
    ("- goal_radius_m ", "- goal_radius_m: abc ", 7, "parameters.goal_radius_m"),
    ("- n_consecutive ", "- n_consecutive: 0 ", 6, "parameters.n_consecutive"),
    ("- goal_radius_m ", "- goal_radius_m: .nan ", 7, "parameters.goal_radius_m"),
    ("- goal_radius_m ", "- goal_radius: 1.0 ", 7, "parameters[1]"),
    ("{window: $n_consecutive}", "{window: 0}", 13, "Tick/Perceive.window"),
    ("root:", "subtrees: {__main__: Perceive}\nroot:", 8, "subtrees.__main__"),
])
def test_tree_parameters_of_the_wrong_type_or_range(tmp_path, run_cli, old, new, line, field):
    p = tmp_path / "t.yaml"
    assert old in TREE, old
    p.write_text(TREE.replace(old, new))
    one_line(*run_cli("validate", p)[::2], p, line, field)


def rotate(**kw):
    args = {"angle_deg": 45, "rate": 1.0, "advance_m": 0, "advance_speed": 0.5, "turn_back": "false", "pass_m": 0, **kw}
    return "<RotateLeft " + " ".join(f'{k}="{v}"' for k, v in args.items()) + "/>"


@pytest.mark.parametrize("body,line,field", [
    (rotate(rate=0), 4, "Main/ReactiveSequence/RotateLeft.rate"),
    (rotate(angle_deg="nan"), 4, "Main/ReactiveSequence/RotateLeft.angle_deg"),
    (rotate(pass_m=1.0), 4, "Main/ReactiveSequence/RotateLeft"),  # a pass needs turn_back: a constraint between two
    ("<Inverter>" * 900 + '<Perceive window="3"/>' + "</Inverter>" * 900, 4, None),
])
def test_xml_trees_with_bad_values_or_too_deep(tmp_path, run_cli, body, line, field):
    p = tmp_path / "t.xml"
    p.write_text('<root BTCPP_format="4" main_tree_to_execute="Main">\n<BehaviorTree ID="Main">\n<ReactiveSequence>\n'
                 f'{body}\n</ReactiveSequence>\n</BehaviorTree>\n</root>\n')
    one_line(*run_cli("validate", p)[::2], p, line, field)


def test_subtree_chains_and_doubling_subtrees_are_refused_before_they_are_built(tmp_path, run_cli):
    chain = "".join(f'<BehaviorTree ID="S{i}"><SubTree ID="S{i + 1}"/></BehaviorTree>\n' for i in range(500))
    p = tmp_path / "chain.xml"
    p.write_text(f'<root main_tree_to_execute="S0">\n{chain}<BehaviorTree ID="S500"><Perceive window="3"/></BehaviorTree>\n</root>\n')
    assert "deeper than" in one_line(*run_cli("validate", p)[::2], p)
    double = "".join(f"  D{i}: {{Sequence: {{memory: false, children: [{{SubTree: {{ID: D{i + 1}}}}}, "
                     f"{{SubTree: {{ID: D{i + 1}}}}}]}}}}\n" for i in range(30))
    p = tmp_path / "double.yaml"
    p.write_text(f"root: {{SubTree: {{ID: D0}}}}\nsubtrees:\n{double}  D30: {{Perceive: {{window: 3}}}}\n")
    assert "more than" in one_line(*run_cli("validate", p)[::2], p)


def test_memory_trap_warns_with_the_line_and_what_to_use(tmp_path, run_cli):
    p = tmp_path / "t.xml"
    p.write_text('<root main_tree_to_execute="Main">\n<BehaviorTree ID="Main">\n<Sequence>\n<Perceive window="3"/>\n'
                 '<FollowPolicy/>\n</Sequence>\n</BehaviorTree>\n</root>\n')
    code, out, err = run_cli("validate", p)
    assert code == 0 and "ok" in out
    assert re.match(rf"{re.escape(str(p))}:4: .*Perceive.*warning: .*ReactiveSequence", err.strip()), err
    p.write_text(p.read_text().replace("Sequence>", "ReactiveSequence>"))
    assert run_cli("validate", p)[2].strip() == ""
    y = tmp_path / "t.yaml"  # the same check for YAML trees, through a subtree
    y.write_text("root: {Sequence: {children: [{SubTree: {ID: Eyes}}, FollowPolicy]}}\nsubtrees:\n  Eyes: {Perceive: {window: 3}}\n")
    assert "warning" in run_cli("validate", y)[2]


# --- model folders ------------------------------------------------------------------------------------------------
def model_copy(tmp_path):
    from infer_bt.ood.model_folder import policy_folder

    dst = tmp_path / "model"
    shutil.copytree(policy_folder("default"), dst)
    return dst


def damage_truncate(f):
    f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])


def damage_garble(f):
    data = bytearray(f.read_bytes())
    for i in range(1000, len(data), 997):
        data[i] ^= 0x5A
    f.write_bytes(bytes(data))


@pytest.mark.parametrize("name,damage", [
    ("policy.pt", damage_truncate), ("policy.pt", damage_garble), ("patch.npz", damage_garble),
    ("proximity.pt", lambda f: f.unlink()), ("ranges.pt", damage_truncate), ("band.json", damage_truncate),
    ("band.json", lambda f: f.write_text(json.dumps({k: v for k, v in json.loads(f.read_text()).items() if k != "bins"}))),
    ("band.json", lambda f: f.write_text(f.read_text().replace('"width":', '"width":NaN,"x":', 1))),
])
def test_a_damaged_model_folder_is_refused_by_validate_and_run(tmp_path, run_cli, name, damage):
    model = model_copy(tmp_path)
    damage(model / name)
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("policy: default", f"policy: {model}"))
    one_line(*run_cli("validate", p)[::2], p, 6, "policy")
    one_line(*run_cli("run", p, "--quiet")[::2], p, 6, "policy")


def test_nan_band_widths_cannot_be_loaded():
    from infer_bt.ood.band import FunctionalBand

    good = {"kind": "plain", "alpha": 0.5, "width": 1.0, "mu": [1.0, 2.0], "mod": [1.0, 1.0], "n_mu": 3, "n_w": 3}
    FunctionalBand.from_dict(good)
    for bad in ({"width": float("nan")}, {"mu": [1.0, float("nan")]}, {"mod": [0.0, 1.0]}, {"alpha": 1.5}):
        with pytest.raises(ValueError):
            FunctionalBand.from_dict({**good, **bad})


# --- outputs ------------------------------------------------------------------------------------------------------
def test_outputs_are_checked_before_the_run_and_never_replace_an_input_or_a_device(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION)
    one_line(*run_cli("run", p, "--json", p, "--quiet")[::2], p, None, "--json")
    assert p.read_text() == MISSION
    one_line(*run_cli("run", p, "--json", "/dev/full", "--quiet")[::2], "/dev/full", None, "--json")
    assert Path("/dev/full").is_char_device()
    (tmp_path / "ro").mkdir(mode=0o500)
    if not (tmp_path / "ro").stat().st_mode & 0o200 or True:
        code, _, err = run_cli("run", p, "--json", tmp_path / "dir_not_file", "--trace", tmp_path / "dir_not_file", "--quiet")
        assert code == 2 and "both" in err
    s = tmp_path / "s.json"
    s.write_text("{}")
    one_line(*run_cli("plot", s, "--out", s)[::2], s, None, "--out")


@pytest.mark.parametrize("content", [b"[]", b"null", b"42", b"{", b"\x00\x01"])
def test_plot_refuses_what_is_not_a_summary(tmp_path, run_cli, content):
    s = tmp_path / "s.json"
    s.write_bytes(content)
    one_line(*run_cli("plot", s, "--out", tmp_path / "p.png")[::2], s)


def test_plot_refuses_a_damaged_recording(tmp_path, run_cli):
    r = tmp_path / "r.rrd"
    r.write_bytes(b"RRF2" + bytes(range(256)) * 4)
    one_line(*run_cli("plot", r, "--out", tmp_path / "p.png")[::2], r)


def test_a_summary_with_an_enormous_world_is_refused_not_drawn(tmp_path, run_cli):
    s = tmp_path / "s.json"
    world = {"style": "campus", "segments": [{"kind": "corridor", "length_m": 5000}] * 200}
    s.write_text(json.dumps({"mission": "m", "tree": "t", "seed": 0, "outcome": "completed", "events": [],
                             "world": world, "track": {"t_s": [0.0], "pose": [[0, 0, 0]], "score": [None],
                                                       "bound": [None], "ood": [False]}}))
    one_line(*run_cli("plot", s, "--out", tmp_path / "p.png")[::2], s)


# --- usage errors -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args", [["validate"], ["run", "--no-such-option", "x"], ["eval", "--seeds", "zero"], ["nope"]])
def test_usage_errors_are_one_line_and_exit_2(run_cli, args):
    code, _, err = run_cli(*args)
    lines = [x for x in err.splitlines() if x.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("usage error: "), err


def test_a_detector_the_model_has_not_calibrated(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("policy: default", "policy: default\ndetector: flowz"))
    msg = one_line(*run_cli("validate", p)[::2], p, None, "detector")
    assert "no calibrated detector 'flowz'" in msg and "vib_kl" in msg  # it lists what the folder has
    code, _, err = run_cli("run", "nf2_dead_end", "--detector", "flowz")
    assert code == 2 and err.strip().startswith("--detector:") and "proximity, vib_kl" in err
    code, _, err = run_cli("eval", "--detector", "vib_kl,flowz", "--seeds", "1")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "flowz" in err


def test_an_infeasible_goal_is_refused_rather_than_ignored(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("type: dead_end", "type: infeasible_goal"))
    line = next(i for i, x in enumerate(MISSION.splitlines(), 1) if "type: dead_end" in x)
    msg = one_line(*run_cli("validate", p)[::2], p, line, "failures.0.type")
    assert "needs a goal-conditioned policy" in msg and "'default' follows a path" in msg


def test_benchmark_ood_refuses_an_odd_test_set_and_a_band_it_cannot_relevel(tmp_path, run_cli):
    code, _, err = run_cli("benchmark-ood", "--out", tmp_path / "b", "--n", "3")
    assert code == 2 and "--n: 3 is odd" in err and len(err.strip().splitlines()) == 1
    folder = tmp_path / "old"
    shutil.copytree(ROOT / "infer_bt/assets/default", folder)
    cal = json.loads((folder / "band.json").read_text())
    cal["band"].pop("deviations")  # a folder calibrated before bands kept their deviations
    (folder / "band.json").write_text(json.dumps(cal))
    code, _, err = run_cli("benchmark-ood", "--model", folder, "--detector", "proximity", "--out", tmp_path / "b")
    assert code == 2 and "recalibrate" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b" / "benchmark.json").exists()  # nothing written


def test_calibrate_refuses_change_data_that_is_not_a_dataset(tmp_path, run_cli, tiny_trained):
    folder = tiny_trained.save(tmp_path / "m")
    code, _, err = run_cli("calibrate", "--model", folder, "--data", tiny_trained.calib, "--change-data", tmp_path / "no")
    assert code == 2 and err.strip().startswith("--change-data:") and len(err.strip().splitlines()) == 1
    assert not (folder / "band.json").exists()  # refused before any work
