"""Recordings, the live view and plots: read back and checked against the run that made them."""

import io
import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest
from rich.console import Console

from infer_bt.mission.runner import MissionRunner, load_policy
from infer_bt.mission.schema import load_mission
from infer_bt.viz.live import LiveView
from infer_bt.viz.recording import Recording
from infer_bt.viz.rerun_log import RerunLogger

from .test_cli import ROOT, cli


class StatusTape:
    """An observer that writes down what the tree's visited set said at every tick."""

    def __init__(self):
        self.ticks = {}

    def on_tick(self, runner):
        from infer_bt.viz.tree_layout import TreeLayout

        layout = TreeLayout.of(runner.root)
        self.ticks[runner.robot.ticks] = dict(zip(layout.ids, layout.statuses(runner.snapshot.visited)))


@pytest.fixture(scope="module")
def blackout_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    tape = StatusTape()
    mission = load_mission(ROOT / "missions/nf1_sensor_failure.yaml")
    runner = MissionRunner(mission, "infer", 0, policy=load_policy("default"), trace=tmp / "t.jsonl",
                           observers=[RerunLogger(save=tmp / "run.rrd"), tape])
    rec = runner.run()
    rows = [json.loads(x) for x in (tmp / "t.jsonl").read_text().splitlines()]
    return rec, Recording.read(tmp / "run.rrd"), rows, tape, tmp


def test_recording_series_equal_the_trace(blackout_run):
    rec, recording, rows, _, _ = blackout_run
    assert rec.outcome == "help_requested"
    for entity, key in (("detector/score", "score"), ("detector/kl", "kl"), ("detector/bound", "bound")):
        series = recording.scalars(entity)
        assert sorted(series) == [r["tick"] for r in rows]
        assert all(series[r["tick"]] == pytest.approx(r[key], abs=1e-4) for r in rows)
    v = recording.scalars("command/v")
    assert all(v[r["tick"]] == pytest.approx(r["cmd"][0], abs=1e-4) for r in rows)


def test_recorded_tree_statuses_are_the_visited_set_at_each_tick(blackout_run):
    _, recording, rows, tape, _ = blackout_run
    docs = recording.column("tree/status", "TextDocument:text")
    assert sorted(docs) == sorted(tape.ticks)
    for tick, text in docs.items():
        got = dict(line.split(": ") for line in text[0].splitlines())
        assert got == tape.ticks[tick]
    # the active leaf of the trace is among the nodes ticked that tick, and not-ticked nodes are marked so
    by_tick = {r["tick"]: r["active"] for r in rows}
    for tick, statuses in tape.ticks.items():
        active = [n for n, s in statuses.items() if n.rsplit(".", 1)[-1] == by_tick[tick]]
        assert active and all(statuses[n] != "NOT_TICKED" for n in active)
    colours = recording.column("tree/graph", "GraphNodes:colors")
    assert len(colours) == len(rows) and len(set(map(tuple, colours.values()))) > 2  # colours change with the branch


def test_camera_and_heatmap_images_have_the_camera_strip_shape(blackout_run):
    _, recording, rows, _, _ = blackout_run
    for entity in ("cameras/rgb", "cameras/heatmap"):
        blobs = recording.column(entity, "EncodedImage:blob")
        assert len(blobs) == len(rows)
        img = cv2.imdecode(np.frombuffer(bytes(blobs[rows[5]["tick"]][0]), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (48, 192, 3)
    late = rows[-1]["tick"]  # cameras black, so the strip is dark; the overlay is not (the heatmap is drawn on it)
    rgb = cv2.imdecode(np.frombuffer(bytes(recording.column("cameras/rgb", "EncodedImage:blob")[late][0]), np.uint8), 1)
    assert rgb.mean() < 5


def test_events_carry_the_help_reason_and_verify(blackout_run):
    rec, recording, _, _, tmp = blackout_run
    texts = [t[0] for _, t in recording.values("events", "TextLog:text")]
    assert texts[0].startswith("ood_detected") and sum(t.startswith("recovery_action") for t in texts) == 1
    help_line = next(t for t in texts if t.startswith("get_help"))
    assert rec.reason in help_line and "recovery attempt (backtrack)" in help_line
    rerun = shutil.which("rerun")
    assert rerun, "the rerun-sdk wheel ships the rerun CLI"
    r = subprocess.run([rerun, "rrd", "verify", str(tmp / "run.rrd")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_observers_never_steer(tmp_path):
    mission = load_mission(ROOT / "missions/nf2_local_minimum.yaml")
    policy = load_policy("default")
    plain = MissionRunner(mission, "infer", 1, policy=policy).run().as_dict()
    console = Console(file=io.StringIO(), force_terminal=True, width=100)
    live = LiveView(console, hz=1000.0)
    watched = MissionRunner(mission, "infer", 1, policy=policy,
                            observers=[RerunLogger(save=tmp_path / "r.rrd"), live]).run().as_dict()
    for s in (plain, watched):
        s.pop("wall_time_s"), s.pop("step_ms")
    assert plain == watched
    shown = console.file.getvalue()
    assert live.renders > 10 and "RecoveryRetry" in shown and "ood_detected" in shown and "score" in shown


def test_plot_draws_a_summary_and_rejects_a_bad_one(tmp_path):
    r = cli("run", ROOT / "missions/nf2_dead_end.yaml", "--json", tmp_path / "s.json", "--rerun", tmp_path / "r.rrd")
    assert r.returncode == 0, r.stderr
    assert "rerun " + str(tmp_path / "r.rrd") in r.stdout.replace("\n", "") and "detections" in r.stdout
    r = cli("plot", tmp_path / "s.json", "--out", tmp_path / "p.png")
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(tmp_path / "p.png"))
    assert img.shape[0] > 500 and img.shape[1] > 1000 and img.std() > 10
    r = cli("plot", tmp_path / "r.rrd", "--out", tmp_path / "p2.png")  # the same picture from the recording
    assert r.returncode == 0, r.stderr
    assert cv2.imread(str(tmp_path / "p2.png")).shape == img.shape
    (tmp_path / "bad.json").write_text("{not json")
    r = cli("plot", tmp_path / "bad.json", "--out", tmp_path / "q.png")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "q.png").exists()
