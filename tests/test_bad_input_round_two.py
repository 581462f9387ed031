"""The second round of bad input, case by case: YAML's own scalar types, damaged calibrations, outputs that would
land on a run's inputs, temporaries, signals during start-up, a full disk, and damaged summaries for `plot`."""

import copy
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_bad_input import MISSION, model_copy, one_line

ROOT = Path(__file__).resolve().parents[1]
WIDTH = json.loads((ROOT / "infer_bt/assets/default/band.json").read_text())["band"]["width"]


def line_of(text: str, needle: str) -> int:
    return next(i for i, x in enumerate(text.splitlines(), 1) if needle in x)


@pytest.mark.parametrize("old,new,what", [
    ("seed: 0", "seed: 2024-02-30", "valid integer"),  # a date stays text: no datetime is ever built
    ("seed: 0", "seed: !!int 0x", "not an integer"),
    ("seed: 0", "seed: !!bool maybe", "not true or false"),
    ("seed: 0", "seed: !!timestamp 2024-01-01", "!!timestamp"),
    ("seed: 0", "seed: !!set {a}", "!!set"),
    ("seed: 0", "seed: !!binary aGVsbG8=", "!!binary"),
    ("seed: 0", "seed: " + "9" * 4301, "4301 digits"),
    ("seed: 0", "seed: 1:30", "valid integer"),  # not 90: no YAML 1.1 sexagesimals
    ("seed: 0", "seed: true", "not true/false"),
    ("seed: 0", "seed: 0\x07", "U+0007"),
    ("seed: 0", "seed: 0\uffff", "U+FFFF"),
    ("{type: dead_end, t_s: 8.0}", "{type: local_minimum, t_s: 0, ahead_m: 0.5}", "greater than or equal to 2"),
])
def test_yaml_scalars_a_mission_cannot_mean(tmp_path, run_cli, old, new, what):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace(old, new), encoding="utf-8")
    msg = one_line(*run_cli("validate", p)[::2], p, line_of(MISSION, old))
    assert what in msg, msg


def test_yes_is_a_word_not_a_flag_and_a_subtree_cycle_names_its_line(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("n_consecutive: 4", "n_consecutive: 4\nrecovery: {rotate_deg: yes}"))
    one_line(*run_cli("validate", p)[::2], p, line_of(MISSION, "n_consecutive") + 1, "recovery.rotate_deg")
    t = tmp_path / "t.yaml"
    t.write_text("root: {SubTree: {ID: Loop}}\nsubtrees:\n  Loop: {SubTree: {ID: Loop}}\n")
    assert "subtree cycle" in one_line(*run_cli("validate", t)[::2], t, 3)


def test_validate_gives_each_file_its_own_verdict(tmp_path, run_cli):
    good, bad = tmp_path / "a.yaml", tmp_path / "b.yaml"
    good.write_text(MISSION)
    bad.write_text(MISSION.replace("seed: 0", "seed: !!int 0x"))
    code, out, err = run_cli("validate", good, bad, "nf1_sensor_failure")
    assert code == 2 and f"{good}: ok" in out and "nf1_sensor_failure.yaml: ok" in out
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"{bad}:4:")


def test_a_waypoint_off_the_route_is_refused_by_validate_and_run(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("end_m: 25,", "waypoint: [5000, 5000],"))
    line = line_of(MISSION, "end_m: 25")
    assert "not on the route" in one_line(*run_cli("validate", p)[::2], p, line, "legs.0.waypoint")
    one_line(*run_cli("run", p, "--quiet")[::2], p, line, "legs.0.waypoint")


@pytest.mark.parametrize("damage", [
    lambda t: t.replace(f'"width":{WIDTH}', '"width":1e400', 1),
    lambda t: t.replace(f'"width":{WIDTH}', '"width":1e300', 1),
    lambda t: t.replace(f'"width":{WIDTH}', '"width":null', 1),
    lambda t: t.replace(f'"width":{WIDTH}', '"width":true', 1),
    lambda t: t.replace(f'"width":{WIDTH}', '"width":0', 1),
    lambda t: t.replace(f'"width":{WIDTH}', f'"width":{str(WIDTH)[1] + str(WIDTH)[0] + str(WIDTH)[2:]}', 1),
    lambda t: t.replace(f'"width":{WIDTH}', '"width":' + "9" * 5000, 1),
    lambda t: t.replace('"n_mu":', '"n_mu":1e400,"x":', 1),
    lambda t: t[:-1] + ',"deep":' + "[" * 100_000 + "]" * 100_000 + "}",
    lambda t: t.replace('"top_k":5', '"top_k":1e9', 1),
    lambda t: t.replace('"top_k":5', '"top_k":100000', 1),
], ids=["1e400", "1e300", "null", "true", "zero", "digits-swapped", "5000-digits", "n_mu-1e400", "deep", "top_k-1e9",
        "top_k-beyond-the-grid"])
def test_a_calibration_no_calibration_produces_is_refused(tmp_path, run_cli, damage):
    model = model_copy(tmp_path)
    text = (model / "band.json").read_text()
    damaged = damage(text)
    assert damaged != text
    (model / "band.json").write_text(damaged)
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("policy: default", f"policy: {model}"))
    line = line_of(MISSION, "policy:")
    one_line(*run_cli("validate", p)[::2], p, line, "policy")
    one_line(*run_cli("run", p, "--quiet")[::2], p, line, "policy")


def test_a_model_file_that_is_a_device_is_never_read(tmp_path, run_cli):
    model = model_copy(tmp_path)
    (model / "ranges.pt").unlink()
    os.symlink("/dev/zero", model / "ranges.pt")
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("policy: default", f"policy: {model}"))
    assert "not a regular file" in one_line(*run_cli("validate", p)[::2], p, line_of(MISSION, "policy:"), "policy")


def test_a_fifo_is_refused_without_being_waited_on(tmp_path):
    fifo = tmp_path / "m.yaml"
    os.mkfifo(fifo)
    tree_user = tmp_path / "t.yaml"
    tree_user.write_text(MISSION.replace("tree: infer", f"tree: {fifo}"))
    for args in (["validate", fifo], ["run", fifo, "--quiet"], ["validate", tree_user]):
        r = subprocess.run([sys.executable, "-m", "infer_bt.entry", *map(str, args)], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 2 and "not a regular file" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_outputs_never_land_on_the_runs_own_inputs_or_through_a_link(tmp_path, run_cli):
    model = tmp_path / "model"
    shutil.copytree(ROOT / "infer_bt/assets/default", model)
    tree = tmp_path / "mytree.yaml"
    shutil.copy(ROOT / "trees/infer.yaml", tree)
    p = tmp_path / "m.yaml"
    p.write_text(MISSION.replace("tree: infer", f"tree: {tree}").replace("policy: default", f"policy: {model}"))
    for option, target in (("--json", tree), ("--json", model / "band.json"), ("--rerun", model / "policy.pt"),
                           ("--trace", ROOT / "missions/campus_300m.yaml")):
        before = target.read_bytes()
        one_line(*run_cli("run", p, option, target, "--quiet")[::2], target, None, option)
        assert target.read_bytes() == before
    (tmp_path / "target.json").write_text("{}")
    os.symlink(tmp_path / "target.json", tmp_path / "link.json")
    one_line(*run_cli("run", "nf2_dead_end", "--json", tmp_path / "link.json", "--quiet")[::2], tmp_path / "link.json",
             None, "--json")
    one_line(*run_cli("preview", "nf2_dead_end", "--out", "/dev/full")[::2], "/dev/full", None, "--out")
    one_line(*run_cli("preview", "nf2_dead_end", "--out", tmp_path)[::2], tmp_path, None, "--out")
    one_line(*run_cli("collect", "--out", p, "--episodes", "1", "--seed", "0")[::2], p, None, "--out")
    assert p.read_text().startswith(MISSION[:20])


def test_temporaries_are_unique_short_and_never_left_behind(tmp_path):
    from infer_bt.mission.summary import TraceWriter
    from infer_bt.output_files import clear_stale, write_atomic

    long_name = tmp_path / ("x" * 250 + ".json")  # a name that exists; its temporary must too
    write_atomic(long_name, "{}")
    assert long_name.read_text() == "{}"
    (tmp_path / ".t.jsonl.tmp").mkdir()  # where an older version put its temporary
    a, b = TraceWriter(tmp_path / "t.jsonl"), TraceWriter(tmp_path / "t.jsonl")  # two writers: two temporaries
    assert a.tmp != b.tmp
    for i in range(100):
        a.write({"w": "a", "i": i})
        b.write({"w": "b", "i": i})
    a.close()
    b.close()
    rows = [json.loads(x) for x in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert [r["i"] for r in rows] == list(range(100)) and {r["w"] for r in rows} == {"b"}  # whole, the last one's
    dead = 2**22 + 12345  # above Linux's pid_max: no process has it
    stale = tmp_path / f".s.json.{dead}.abcdefgh.tmp"
    stale.write_text("partial")
    ours = tmp_path / f".s.json.{os.getpid()}.abcdefgh.tmp"
    ours.write_text("in progress")
    assert clear_stale(tmp_path) == [stale] and ours.exists() and not stale.exists()


def test_a_full_disk_drops_the_trace_and_still_writes_the_summary(tmp_path, run_cli, monkeypatch):
    from infer_bt.mission import summary

    def full(self, row):
        self._drop(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))

    monkeypatch.setattr(summary.TraceWriter, "write", full)
    trace, out = tmp_path / "t.jsonl", tmp_path / "s.json"
    code, _, err = run_cli("run", "nf2_dead_end", "--trace", trace, "--json", out, "--quiet")
    assert code == 2 and err.strip() == f"{trace}: cannot write: No space left on device", err
    assert json.loads(out.read_text())["outcome"] == "help_requested" and not trace.exists()
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


def test_a_signal_during_start_up_is_one_line_and_leaves_nothing(tmp_path):
    for sig, code in ((signal.SIGTERM, 143), (signal.SIGINT, 130)):
        proc = subprocess.Popen([sys.executable, "-m", "infer_bt.entry", "run", "nf2_dead_end", "--json", "s.json",
                                 "--rerun", "a.rrd", "--quiet"], cwd=tmp_path, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)  # importing torch and loading the model take longer than this
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == code and len(err.strip().splitlines()) == 1, err
        assert signal.Signals(sig).name in err and os.listdir(tmp_path) == []


@pytest.mark.parametrize("damage", [
    lambda s: s["track"].__setitem__("pose", [0.0] * len(s["track"]["pose"])),
    lambda s: s["track"].__setitem__("score", s["track"]["score"][:3]),
    lambda s: s.__setitem__("events", [1, 2, 3]),
    lambda s: s.__setitem__("events", [{"t_s": 1.0}]),
    lambda s: s.__setitem__("sites", [{"type": "dead_end", "at_m": 1e9, "xy": [0, 0], "side": None}]),
    lambda s: s.__setitem__("events", [{"t_s": 1.0, "kind": "blocked", "detail": None}] * 100_000),
    lambda s: s.__setitem__("world", {"style": "campus", "segments": [{"kind": "corridor", "length_m": 5000}] * 4}),
], ids=["1-D pose", "short series", "events not objects", "event without kind", "far site", "100k events", "20 km world"])
def test_plot_refuses_a_damaged_summary_in_one_line(tmp_path, run_cli, summary, damage):
    s = copy.deepcopy(summary)
    damage(s)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(s))
    one_line(*run_cli("plot", p, "--out", tmp_path / "p.png")[::2], p)


def test_plot_draws_a_name_with_mathtext_and_escapes_literally(tmp_path, run_cli, summary):
    s = copy.deepcopy(summary)
    s["mission"] = "$\\frac{a}{$ \x1b[31m"
    p = tmp_path / "s.json"
    p.write_text(json.dumps(s))
    code, _, err = run_cli("plot", p, "--out", tmp_path / "p.png")
    assert code == 0 and (tmp_path / "p.png").stat().st_size > 10_000, err


@pytest.fixture(scope="module")
def summary() -> dict:
    """A short run's summary (5 m of nf2_dead_end's corridor, no failure)."""
    from infer_bt.mission.runner import run_mission
    from infer_bt.mission.schema import load_mission

    m = load_mission("nf2_dead_end").model_copy(update={"failures": []})
    m.legs[0].end_m, m.legs[0].time_budget_s = 5.0, 20.0
    return run_mission(m)[0].as_dict()


def test_a_damaged_dataset_is_bad_input_naming_the_file(tmp_path, run_cli, tiny_trained):
    data = tmp_path / "data"
    shutil.copytree(tiny_trained.calib, data)
    manifest = json.loads((data / "manifest.json").read_text())
    first = data / manifest["episodes"][0]["file"]
    first.write_bytes(first.read_bytes()[:100])  # a truncated episode
    code, _, err = run_cli("train", "--data", data, "--out", tmp_path / "m", "--epochs", "1")
    assert code == 2 and err.strip().startswith(str(first)) and len(err.strip().splitlines()) == 1, err
    manifest["episodes"][0]["file"] = "../../elsewhere.npz"
    (data / "manifest.json").write_text(json.dumps(manifest))
    code, _, err = run_cli("train", "--data", data, "--out", tmp_path / "m", "--epochs", "1")
    assert code == 2 and err.startswith("--data:") and "inside the dataset folder" in err, err
    (data / "manifest.json").write_text("[" * 100_000)
    code, _, err = run_cli("calibrate", "--model", tmp_path / "m", "--data", data)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "internal error" not in err, err


def test_the_expert_driver_writes_its_outputs_with_a_recording_asked_for(tmp_path, run_cli):
    code, _, err = run_cli("run", "nf2_dead_end", "--driver", "expert", "--rerun", tmp_path / "e.rrd", "--json",
                           tmp_path / "e.json", "--quiet")
    assert code == 0 and json.loads((tmp_path / "e.json").read_text())["tree"] == "expert", err
