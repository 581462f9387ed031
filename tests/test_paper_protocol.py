"""The paper's detection / recognition counting on hand-built trajectories, and ground-truth bins from geometry."""

import numpy as np
import pytest

from infer_bt.evaluation.paper_protocol import (
    ScoredTrajectory,
    alpha_at_tpr,
    circle_points,
    curve_auc,
    detection_auc,
    detection_points,
    failure_objects,
    recognition,
    segment_points,
    truth_bins,
    widths,
)
from infer_bt.sim.failures import place_dead_end
from infer_bt.sim.pedestrians import Crowd, close_pedestrian
from infer_bt.sim.render import CameraRig
from infer_bt.sim.robot import SimRobot

from .conftest import world_spec


def _traj(dev, onset=None, mass=None, truth=None):
    dev = np.asarray(dev, float)
    return ScoredTrajectory(dev, np.zeros((len(dev), 3)) if mass is None else np.asarray(mass, float), onset,
                            None if truth is None else np.asarray(truth, bool))


def test_detection_counts_frames_from_the_onset_and_any_frame_of_a_normal_run():
    fail = [_traj([9, 0, 0, 3], onset=2), _traj([0, 0, 5, 0], onset=2)]  # the 9 before the onset does not count
    normal = [_traj([0, 2, 0, 0]), _traj([0, 0, 0, 4])]
    pts = detection_points(fail + normal, {0.1: 6.0, 0.2: 3.5, 0.3: 2.5, 0.5: 1.0})
    assert [(p["fpr"], p["tpr"]) for p in pts] == [(0.0, 0.0), (0.5, 0.5), (0.5, 1.0), (1.0, 1.0)]
    # (0,0) (0.5,0.5) (0.5,1) (1,1): 0.5·0.25 + 0.5·1 = 0.625
    assert detection_auc(pts) == pytest.approx(0.625)
    assert alpha_at_tpr(pts, 0.9) == 0.3 and alpha_at_tpr(pts, 0.5) == 0.2
    with pytest.raises(ValueError):
        detection_points(fail, {0.1: 1.0})


def test_curve_auc_of_the_chance_line_and_of_a_perfect_detector():
    assert curve_auc([0.5], [0.5]) == pytest.approx(0.5)
    assert curve_auc([0.0], [1.0]) == pytest.approx(1.0)


def test_widths_are_the_conformal_quantiles_of_the_calibration_maxima():
    w = widths(np.arange(1, 20), [0.05, 0.5])  # n = 19: ranks ceil(20·0.95) = 19 and ceil(20·0.5) = 10
    assert w == {0.05: 19.0, 0.5: 10.0}


def test_recognition_scores_only_flagged_frames_and_reads_the_truth_from_the_onset():
    truth = [[0, 0, 1]] * 4
    good = _traj([0, 0, 5, 5], onset=2, mass=[[9, 9, 9]] * 2 + [[0.1, 0.2, 0.9]] * 2, truth=truth)
    left = _traj([0, 0, 5, 0], onset=2, mass=[[0, 0, 0]] * 2 + [[0.9, 0.1, 0.2], [0.9, 0.1, 0.2]],
                 truth=[[1, 0, 0]] * 4)  # its last frame is not flagged: it scores 0 everywhere
    r = recognition([good, left, _traj([9, 9, 9, 9])], width=1.0)  # the normal trajectory is not read
    assert r["right"]["positives"] == 2 and r["right"]["negatives"] == 2
    assert r["right"]["auc"] == pytest.approx(1.0)  # 0.9, 0.9 against 0.2 and 0 (unflagged)
    assert r["left"]["auc"] == pytest.approx(0.5)  # positives 0.9 (wins twice), 0 (unflagged: loses twice) against 0.1, 0.1
    assert r["middle"]["auc"] is None  # never a positive


def test_truth_bins_of_a_pedestrian_at_a_known_bearing_and_a_barrier_ahead():
    rig = CameraRig()  # 140°: left camera 23.3°-70°, middle ±23.3°, right −70°…−23.3°
    pose = np.array([1.0, 2.0, np.pi / 2])
    for bearing, expect in ((50.0, (True, False, False)), (0.0, (False, True, False)), (-50.0, (False, False, True))):
        a = pose[2] + np.radians(bearing)
        ped = circle_points(pose[:2] + 1.2 * np.array([np.cos(a), np.sin(a)]), 0.2)
        assert truth_bins(pose, rig, [ped]) == expect
    barrier = segment_points(pose[:2] + (-1.5, 2.0), pose[:2] + (1.5, 2.0))  # 2 m ahead, 3 m wide: ±37°
    assert truth_bins(pose, rig, [barrier]) == (True, True, True)
    behind = circle_points(pose[:2] + (0.0, -1.5), 0.2)
    assert truth_bins(pose, rig, [behind]) == (False, False, False)
    assert truth_bins(pose, rig, [], blackout=True) == (True, True, True)


def test_failure_objects_come_from_the_simulated_world():
    robot = SimRobot(world_spec("corridor", 30), seed=0, render=False, pedestrians=False)
    assert failure_objects(robot.world, Crowd()) == []
    place_dead_end(robot.world, 6.0)
    crowd = Crowd()
    crowd.add(close_pedestrian(robot.pose, "left", 1.0, 45.0, 3.0, robot.world.style, np.random.default_rng(0)))
    objs = failure_objects(robot.world, crowd)
    assert len(objs) >= 2
    bins = truth_bins(robot.pose, CameraRig(), objs)
    assert bins[0] and bins[1]  # the pedestrian on the left, the barrier ahead


@pytest.mark.parametrize("sides", [1, 2])
def test_a_band_relevelled_at_another_alpha_equals_one_fitted_there(sides):
    """The protocol traces α: `FunctionalBand.at` re-levels a calibrated band from its saved deviations."""
    from infer_bt.ood.band import FunctionalBand

    W = np.random.default_rng(0).normal(size=(40, 20))
    band = FunctionalBand.fit(W, 0.1, rng=np.random.default_rng(3), sides=sides)
    for a in (0.05, 0.2, 0.5):
        ref = FunctionalBand.fit(W, a, rng=np.random.default_rng(3), sides=sides)
        at = FunctionalBand.from_dict(band.to_dict()).at(a)  # through band.json
        assert at.width == ref.width and at.lower_width == ref.lower_width and at.alpha == a
        np.testing.assert_array_equal(at.bounds(), ref.bounds())
    old = band.to_dict()
    old.pop("deviations")
    with pytest.raises(ValueError, match="recalibrate"):
        FunctionalBand.from_dict(old).at(0.2)  # bands saved before the deviations were kept


def test_the_test_set_has_the_papers_mix():
    from infer_bt.evaluation.paper_benchmark import test_set

    specs = test_set(180)
    fails = [s for s in specs if s.failure]
    count = {f: sum(s.failure == f for s in fails) for f in ("sensor_failure", "dead_end", "local_minimum", "dynamic_obstacle")}
    assert len(fails) == 90 and count == {"sensor_failure": 30, "dead_end": 15, "local_minimum": 15, "dynamic_obstacle": 30}
    assert sum(s.novel for s in fails) == 45 and sum(s.novel for s in specs if not s.failure) == 45
    with pytest.raises(ValueError):
        test_set(7)


def test_benchmark_scores_every_detector_on_the_same_frames(tiny_trained, tmp_path):
    from infer_bt.evaluation.paper_benchmark import benchmark, drive, test_set, write_figure
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    cfg = CalibrationConfig(detector="patch", alpha=0.4, T=20, debounce=1)
    calibrate(tiny_trained.model, tiny_trained.calib, cfg).write(tiny_trained.save(tmp_path / "m"))
    policies = {n: OODAwarePolicy.load(tmp_path / "m", n) for n in ("patch", "vib_kl")}
    rig = policies["patch"].model.cfg.rig()
    ticks = list(drive(test_set(2)[0], rig))  # a sensor failure at 8 s: every bin from then on, none before
    assert len(ticks) == 100 and not any(any(t) for _, t in ticks[:80]) and all(all(t) for _, t in ticks[80:])
    assert ticks[85][0].images.max() == 0
    report = benchmark(policies, n=4, alphas=(0.05, 0.2, 0.5))
    assert set(report["detectors"]) == {"patch", "vib_kl"}
    for d in report["detectors"].values():
        assert 0.0 <= d["detection_auc"] <= 1.0 and len(d["points"]) == 3 and d["step_ms"] > 0
        assert set(d["recognition_auc"]) == {"left", "middle", "right"}
    write_figure(report, tmp_path / "fig3.png")
    assert (tmp_path / "fig3.png").read_bytes()[:4] == b"\x89PNG"


def test_the_benchmark_scores_the_same_on_two_workers():
    """Each worker loads the shipped detectors itself; the scored trajectories are the same as in this process."""
    from infer_bt.evaluation.paper_benchmark import score_trajectories, test_set
    from infer_bt.ood.policy import OODAwarePolicy

    policies = {"patch": OODAwarePolicy.load("default", "patch")}
    specs = test_set(4)[1:3]
    here, _ = score_trajectories(policies, specs)
    there, ms = score_trajectories(policies, specs, workers=2)
    for a, b in zip(here["patch"], there["patch"]):
        np.testing.assert_array_equal(a.deviation, b.deviation)
        np.testing.assert_array_equal(a.bin_mass, b.bin_mass)
        np.testing.assert_array_equal(a.truth, b.truth)
    assert ms["patch"] > 0
