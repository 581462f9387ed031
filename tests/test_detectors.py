"""The detector interface: each shipped detector's contract, the two-sided band, the alarm's smoother, Otsu bins,
and a detector defined here that drives a mission without any change to `OODAwarePolicy.step`."""

import numpy as np
import pytest

from infer_bt.mission.runner import MissionRunner
from infer_bt.mission.schema import MissionSpec
from infer_bt.ood.alarm import Alarm, KalmanSmoother
from infer_bt.ood.band import FunctionalBand
from infer_bt.ood.bins import HeatmapBins, bin_masses, otsu_masses
from infer_bt.ood.detector import DETECTORS, IMAGES, POSTERIOR, Detector, Evaluation, load_detector, register
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.robot import Observation
from infer_bt.training.calibrate import calibrate
from infer_bt.training.calibration_config import CalibrationConfig
from infer_bt.training.proximity import proximity_frames, train_proximity


@pytest.fixture
def calibrated(tmp_path, tiny_trained):
    """A tiny model folder with every shipped detector calibrated (a two-epoch proximity net included)."""
    from infer_bt.ood.proximity import ProximityConfig
    from infer_bt.sim.render import CameraRig
    from infer_bt.training.proximity import save_proximity

    frames = proximity_frames(1, seed=3, steps=40, every=8, length_m=20.0, rig=CameraRig(width=32, height=24))
    net, m = train_proximity(*frames, ProximityConfig(channels=(8, 8, 8), image=(24, 32)), epochs=1, batch=16,
                             threads=1, val_frames=2)
    folder = tiny_trained.save(tmp_path / "m")
    save_proximity(folder / "proximity.pt", net, m, {})
    cfg = CalibrationConfig(detector="proximity", alpha=0.4, T=20, debounce=1, vib_kl_sides=2, vib_kl_smoothing=0.5)
    result = calibrate(tiny_trained.model, tiny_trained.calib, cfg, proximity=net)
    result.write(folder)
    return folder, result


@pytest.mark.parametrize("name", ["proximity", "vib_kl", "patch", "mahalanobis"])
def test_each_detector_fits_saves_loads_and_evaluates(calibrated, name):
    folder, result = calibrated
    policy = OODAwarePolicy.load(folder, name)
    assert policy.detector_name == name and type(policy.detector) is DETECTORS[name]
    fitted = result.detectors[name].detector
    again = load_detector(policy.detector.to_dict(None), folder)  # the saved entry reads back as the same detector
    assert type(again) is type(fitted)
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (6, 3, 24, 32, 3), dtype=np.uint8)
    np.testing.assert_allclose(again.scores(policy.model, frames), fitted.scores(policy.model, frames), rtol=1e-6)
    for images in (frames[0], np.zeros((3, 24, 32, 3), np.uint8)):  # a camera image and a blackout
        policy.reset()
        p = policy.step(Observation(images=images, pose=np.zeros(3), t=0.0))
        assert p.heatmap.shape == (24, 96) and np.isfinite(p.heatmap).all()
        assert np.isfinite(p.score) and np.isfinite(p.kl) and np.isfinite(p.bin_scores).all()
        assert len(p.bin_ood) == 3 and np.isfinite(p.action).all()
    assert (policy.band.sides == 2) == (name == "vib_kl")  # the KL's band is two-sided here, as configured
    assert (policy.alarm.smoother is not None) == (name == "vib_kl")


def test_two_sided_band_covers_a_synthetic_process_at_its_level():
    """Nominal windows leave a two-sided band (either side) in about a fraction alpha of fresh windows, and a series
    that falls below the nominal mean function is flagged, which a one-sided band never does."""
    rng = np.random.default_rng(0)
    T = 40
    mean_fn = 10 + 3 * np.sin(np.linspace(0, 3, T))

    def windows(n):
        return mean_fn + rng.normal(0, 1.0, (n, T)) + rng.normal(0, 0.5, (n, 1))

    alpha = 0.1
    band = FunctionalBand.fit(windows(3000), alpha, rng=np.random.default_rng(1), sides=2)
    assert band.sides == 2 and band.lower_width is not None and band.lower_width > 0
    rate = band.alarms(windows(4000)).mean()
    assert 0.7 * alpha <= rate <= alpha + 0.02  # each side at alpha/2: the union at most alpha
    fallen = mean_fn[None] - 8.0
    assert band.alarms(fallen).all() and not FunctionalBand.fit(windows(400), alpha).alarms(fallen).any()
    again = FunctionalBand.from_dict(band.to_dict())
    assert again.lower_width == pytest.approx(band.lower_width) and again.lower(3) == pytest.approx(band.lower(3))
    assert band.deviation(5, band.bound(5)) == pytest.approx(1.0) and band.deviation(5, band.lower(5)) == pytest.approx(1.0)
    assert "sides" not in FunctionalBand.fit(windows(50), alpha).to_dict()  # one-sided bands write what they always did


def test_alarm_flags_a_fall_below_a_two_sided_band_and_smooths_what_it_bounds():
    band = FunctionalBand(np.full(5, 10.0), 2.0, np.ones(5), 0.1, 5, 5, lower_width=3.0)
    alarm = Alarm(band)
    assert not alarm.update(0, 11.0).ood and alarm.update(1, 12.5).ood and alarm.update(2, 6.5).ood
    r = alarm.update(3, 7.5)
    assert not r.ood and r.lower == 7.0 and r.bound == 12.0
    smooth = Alarm(band, smoother=KalmanSmoother(q=0.01, r=1.0))
    assert smooth.update(0, 10.0).score == 10.0  # the first tick after a reset passes through
    spike = smooth.update(1, 20.0)
    assert 10.0 < spike.score < 12.0 and not spike.ood  # one spike is smoothed under the bound
    smooth.reset()
    assert smooth.update(0, 20.0).ood  # after a reset nothing is remembered
    flat = KalmanSmoother.fit([np.full(30, 4.0) + np.arange(30) % 2], 0.1)
    assert flat.r == pytest.approx(0.5, rel=0.05) and flat.q == pytest.approx(0.1 * flat.r)


def test_otsu_bins_take_each_bins_share_of_the_hot_pixels():
    heat = np.zeros((12, 36), np.float32)
    heat[:, 27:33] = 5.0  # hot only in the right third
    heat[:, 0:12] = 0.3  # a low haze on the left
    m = otsu_masses(heat)
    assert m[2] > 0 and m[0] == 0 and m[1] == 0
    assert (otsu_masses(np.zeros((12, 36))) == 0).all() and (otsu_masses(np.full((12, 36), 2.0)) == 0).all()
    bins = HeatmapBins.fit(np.array([[0.3, 0.3, 0.3], [0.2, 0.4, 0.3]]), quantile=0.9, measure="otsu")
    assert bins.measure == "otsu" and bins.classify_masses(m)[2] == "right"
    assert bins.classify_masses(otsu_masses(np.zeros((12, 36))))[2] is None  # a blackout names no side
    assert bin_masses(heat)[0] > 0  # the share rule would see the haze


class BrightnessDetector(Detector):
    """A detector defined outside the package: how dark the frame is, with the dark pixels as the heatmap."""

    kind = "test_brightness"
    needs = frozenset({POSTERIOR, IMAGES})

    def evaluate(self, fwd, model):
        darkness = 1.0 - fwd.x[0].mean(1)  # [3 cams, H, W]
        heatmap = darkness.permute(1, 0, 2).reshape(darkness.shape[1], -1).numpy()
        return Evaluation(float(darkness.mean()), heatmap, bin_masses(heatmap))

    def batch_scores(self, fwd, model):
        return (1.0 - fwd.x.mean((1, 2, 3, 4))).numpy()

    def to_dict(self, folder=None):
        return {"kind": self.kind}

    @classmethod
    def from_dict(cls, d, folder):
        return cls()


def test_a_new_detector_drives_a_mission_without_touching_the_step(tiny_trained):
    register(BrightnessDetector)
    try:
        band = FunctionalBand(np.full(10, 0.5), 0.45, np.ones(10), 0.05, 5, 5)  # flags only near-black frames
        policy = OODAwarePolicy(tiny_trained.model, BrightnessDetector(), Alarm(band), HeatmapBins())
        assert load_detector({"kind": "test_brightness"}, None).kind == "test_brightness"
        mission = MissionSpec.model_validate({
            "name": "dark", "seed": 0, "tree": "infer", "world": {"style": "campus", "segments": [
                {"kind": "corridor", "length_m": 20}]},
            "legs": [{"name": "a", "end_m": 15, "time_budget_s": 30}],
            "failures": [{"type": "sensor_failure", "t_s": 3.0}]})
        d = MissionRunner(mission, policy=policy).run().as_dict()
        assert d["outcome"] == "help_requested" and d["detector"] == "test_brightness"
        first = d["first_detection_s"]
        assert first is not None and 3.0 <= first <= 4.0  # black frames from 3 s are what it flags
        assert d["step_ms"] is not None and d["step_ms"] > 0
    finally:
        DETECTORS.pop("test_brightness", None)



def test_the_per_camera_kl_scores_the_camera_that_departs_from_its_nominal_kl():
    import torch

    from infer_bt.ood.posterior import VIBKLDetector, camera_kl

    mu = torch.zeros(4, 6)
    logvar = torch.zeros(4, 6)
    mu[1, 4:] = 3.0  # the right camera's block moves away from the prior: its KL rises
    logvar[2] = -5.0  # every camera's posterior tightens: every KL rises
    kls = camera_kl(mu, logvar)
    assert kls.shape == (4, 3) and torch.allclose(kls.sum(1), 0.5 * (mu**2 + logvar.exp() - 1 - logvar).sum(1))
    det = VIBKLDetector.fit_cameras(np.array([[1.0, 1.0, 1.0], [1.2, 0.8, 1.1], [0.8, 1.2, 0.9]]))
    scores = det.score(mu, logvar).numpy()
    assert scores[1] > scores[0] and scores[2] > scores[0]
    again = VIBKLDetector.from_dict(det.to_dict(), None)
    np.testing.assert_allclose(again.score(mu, logvar).numpy(), scores)
    assert VIBKLDetector().to_dict() == {"kind": "kl"}  # the plain KL writes what band.json always held


def test_calibrate_and_ood_report_from_the_command_line(tmp_path, tiny_trained, run_cli):
    import json

    folder = tiny_trained.save(tmp_path / "m")
    code, out, err = run_cli("calibrate", "--model", folder, "--data", tiny_trained.calib, "--detector", "vib_kl",
                             "--vib-kl-sides", "2", "--chunk", "20", "--alpha", "0.4", "--debounce", "1")
    assert code == 0, err
    cal = json.loads((folder / "band.json").read_text())
    assert cal["detector"] == "vib_kl" and cal["band"]["sides"] == 2 and set(cal["detectors"]) == {"mahalanobis", "patch"}
    assert cal["calibration"]["vib_kl_sides"] == 2 and cal["calibration"]["debounce"] == 1
    assert "vib_kl" in out and "patch" in out
    code, out, err = run_cli("ood-report", "--model", folder, "--out", tmp_path / "r", "--seeds", "1", "--detector",
                             "patch", "--split", "test", "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["detector"] == "patch" and report["split"] == "test" and report["first_seed"] == 100_000
    code, _, err = run_cli("ood-report", "--model", folder, "--out", tmp_path / "r", "--detector", "proximity")
    assert code == 2 and "no calibrated detector 'proximity'" in err


def test_the_calibrate_command_defaults_are_the_shipped_recipe():
    """One source: the recipe build-default calibrates with, RECIPE.json, and the CLI's defaults differ only in the
    default detector (auto resolves to proximity when proximity.pt is there, as in the shipped folder)."""
    import json
    from dataclasses import replace

    from infer_bt.build_default import RECIPE
    from infer_bt.cli.calibrate import CAL as _CAL
    from infer_bt.ood.model_folder import ASSETS

    recipe = CalibrationConfig.from_dict(RECIPE["calibrate"])
    assert replace(_CAL, detector="proximity") == recipe
    shipped = json.loads((ASSETS / "default" / "RECIPE.json").read_text())["calibrate"]
    assert CalibrationConfig.from_dict(shipped) == recipe
    assert json.loads((ASSETS / "default" / "band.json").read_text())["calibration"] == recipe.to_dict()
