"""Random campaigns: the draws are seeded and split, the judging reads the summary as the docs say, a campaign gives the
same report with any number of workers, and a mission's realism section is checked like every other field."""

import json

import numpy as np

from infer_bt.evaluation.campaign import (
    END_CLEAR_M,
    MIN_GAP_M,
    campaign,
    draw_route,
    judge_route,
    targets,
)
from infer_bt.sim.style import FAMILIAR_STYLES
from tests.test_bad_input import MISSION, one_line


def test_the_same_stream_draws_the_same_routes_and_dev_never_meets_test():
    a = [draw_route("dev", i).model_dump() for i in range(20)]
    assert a == [draw_route("dev", i).model_dump() for i in range(20)]
    test = [draw_route("test", i).model_dump() for i in range(20)]
    worlds = {json.dumps(r["world"]) + str(r["seed"]) for r in a}
    assert not worlds & {json.dumps(r["world"]) + str(r["seed"]) for r in test}


def test_routes_keep_to_the_documented_distributions():
    kinds, n_failures, unrecoverable = set(), [], 0
    for i in range(60):
        m = draw_route("dev", i, length_m=300.0)
        assert m.world.style in FAMILIAR_STYLES and 2 <= len(m.world.segments) <= 4
        assert abs(m.world.length_m - 300.0) < 1e-6 and m.legs[-1].end_m == 300.0
        at = [f.at_m for f in m.failures]
        assert at == sorted(at) and min(at) >= END_CLEAR_M and max(at) <= 300.0 - END_CLEAR_M
        assert np.all(np.diff(at) >= MIN_GAP_M - 1e-6)
        rec = [f for f in m.failures if f.type in ("local_minimum", "dynamic_obstacle")]
        assert 1 <= len(rec) <= 3
        unrecoverable += len(m.failures) - len(rec)
        kinds |= {f.type for f in m.failures}
        n_failures.append(len(m.failures))
        assert m.realism.preset == "realistic"
    assert kinds == {"local_minimum", "dynamic_obstacle", "dead_end", "sensor_failure"}
    assert 5 <= unrecoverable <= 25  # a quarter of 60


def _summary(outcome, failures, events, distance_m=300.0, sites=()):
    track_t = np.arange(0, 400, 0.1).round(2).tolist()
    return {"outcome": outcome, "failures": failures, "events": events, "distance_m": distance_m,
            "sites": list(sites), "track": {"t_s": track_t, "pose": [[t, 0.0, 0.0] for t in track_t]}}


def test_judging_counts_recoveries_help_and_false_detections():
    lm = {"type": "local_minimum", "t_s": 50.0, "side": "left", "at_m": 60.0}
    ped = {"type": "dynamic_obstacle", "t_s": 150.0, "side": "right", "at_m": 150.0}
    dead = {"type": "dead_end", "t_s": 250.0, "side": None, "at_m": 260.0}
    sites = [{"type": "local_minimum", "at_m": 60.0, "xy": [60.0, 0.0], "side": "left"},
             {"type": "dead_end", "at_m": 260.0, "xy": [260.0, 0.0], "side": None}]
    events = [{"t_s": 20.0, "kind": "ood_detected", "detail": ""},  # at x = 20: nothing near, false
              {"t_s": 56.0, "kind": "ood_detected", "detail": ""},  # 4 m before the clutter: its own
              {"t_s": 62.0, "kind": "recovered", "detail": None},
              {"t_s": 151.0, "kind": "ood_detected", "detail": ""},  # the pedestrian's
              {"t_s": 155.0, "kind": "recovered", "detail": None},
              {"t_s": 257.0, "kind": "ood_detected", "detail": ""}]
    j = judge_route(_summary("help_requested", [lm, ped, dead], events, sites=sites))
    assert [f.get("recovered", f.get("handled")) for f in j["failures"]] == [True, True, True]
    assert [f["time_to_recover_s"] for f in j["failures"][:2]] == [6.0, 4.0]
    assert j["false_detections"] == 1 and j["false_detection_t_s"] == [20.0]
    stuck = judge_route(_summary("timeout", [lm], events[:2], sites=sites[:1]), end_s=61.0)
    assert stuck["failures"][0]["recovered"] is False
    passed = judge_route(_summary("collision", [lm], events[:3], sites=sites[:1]), end_s=90.0)
    assert passed["failures"][0]["recovered"] is True  # the collision came later, on the nominal stretch
    collided = judge_route(_summary("collision", [dead], [], sites=sites[1:]))
    assert collided["failures"][0]["handled"] is False


def test_a_campaign_gives_the_same_report_with_any_number_of_workers():
    serial = campaign(2, "dev", length_m=100.0, preset="realistic")
    parallel = campaign(2, "dev", length_m=100.0, preset="realistic", workers=2)

    def strip(c):
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in c["runs"]]

    assert strip(serial) == strip(parallel) and serial["report"] == parallel["report"]
    rep = serial["report"]
    assert rep["routes"] == 2 and sum(rep["outcomes"].values()) == 2 and rep["km"] > 0.05
    assert all(r["realism"]["preset"] == "realistic" for r in serial["runs"])
    assert set(targets(rep)) == {"no_collisions", "recovered_90pc", "unrecoverable_all_help", "false_per_km_at_most_1"}


def test_the_campaign_command_writes_its_report_and_figure(tmp_path, run_cli):
    code, out, err = run_cli("campaign", "--routes", "1", "--length", "100", "--json", tmp_path / "c.json",
                             "--plot", tmp_path / "c.png")
    assert code == 0, err
    d = json.loads((tmp_path / "c.json").read_text())["campaigns"][0]
    assert d["preset"] == "realistic" and d["report"]["routes"] == 1
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG" and "targets" in out


def test_a_bad_realism_field_names_its_file_and_line(tmp_path, run_cli):
    p = tmp_path / "m.yaml"
    line = len(MISSION.splitlines()) + 2
    p.write_text(MISSION + "realism:\n  preset: realistic\n  camera: {latency_periods: 5}\n")
    one_line(*run_cli("validate", p)[::2], p, line + 1, "realism.camera.latency_periods")
    p.write_text(MISSION + "realism:\n  preset: lifelike\n")
    assert "ideal" in one_line(*run_cli("validate", p)[::2], p, line)
    p.write_text(MISSION + "realism:\n  odometry: {wheel_slip: 0.1}\n")
    one_line(*run_cli("validate", p)[::2], p, line)


def test_campaign_refuses_a_bad_split_or_preset(run_cli):
    assert "dev" in one_line(*run_cli("campaign", "--split", "train")[::2], "--split")
    assert "realistic" in one_line(*run_cli("campaign", "--preset", "gritty")[::2], "--preset")
