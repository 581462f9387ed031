"""The onset channel: the score over its recent level, its own band, and the cautious policy leaf."""

import numpy as np
import pytest
import torch

from infer_bt.ood.alarm import Alarm
from infer_bt.ood.band import FunctionalBand
from infer_bt.ood.bins import HeatmapBins
from infer_bt.ood.onset import OnsetScore
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.ood.posterior import MahalanobisDetector
from infer_bt.policy.config import PolicyConfig
from infer_bt.policy.model import VIBPolicy, to_input
from infer_bt.robot import Observation

CFG = PolicyConfig(image=(48, 64), latent=16, hidden=32, channels=(8, 16, 16))


def test_ratio_is_the_score_over_the_median_of_the_last_ticks_with_a_floor():
    o = OnsetScore(history=3, floor=20.0)
    got = [o.update(s) for s in (100, 100, 400, 100, 100, 10)]
    # first tick: no level yet; then s / median of up to 3 previous scores
    assert got == pytest.approx([1.0, 1.0, 4.0, 100 / 100, 100 / 100, 10 / 100])
    o.update(400)  # history is now (100, 10, 400): median 100
    assert o.update(300) == pytest.approx(3.0)
    o.reset()
    assert o.update(500) == 1.0  # a reset forgets the level
    low = OnsetScore(history=5, floor=20.0)
    assert [low.update(s) for s in (5, 10, 40)] == pytest.approx([1.0, 10 / 20, 40 / 20])  # the floor, not 7.5


def test_series_restarts_at_a_reset_and_matches_the_tracker():
    rng = np.random.default_rng(0)
    s = rng.uniform(50, 150, 40)
    o = OnsetScore(history=10, floor=30.0)
    a = o.series(s)
    b = o.series(s)  # the calibration's windows each start fresh: no state carried between calls
    np.testing.assert_array_equal(a, b)
    live = OnsetScore(history=10, floor=30.0)
    np.testing.assert_allclose([live.update(x) for x in s], a)
    assert a[0] == 1.0 and np.all(a > 0)
    with pytest.raises(ValueError):
        OnsetScore(history=0)
    with pytest.raises(ValueError):
        OnsetScore(floor=0.0)


def test_round_trip_and_no_band_never_flags():
    band = FunctionalBand(np.ones(5), 0.5, np.ones(5), 0.2, 10, 10)  # 10 windows: a band at alpha 0.2 can fire
    o = OnsetScore.from_dict(OnsetScore(7, 12.5, band).to_dict())
    assert (o.history, o.floor, o.bound(2)) == (7, 12.5, 1.5)
    assert OnsetScore.from_dict(None) is None
    assert OnsetScore(3, 1.0).bound(0) == float("inf")


def _images(rng, level):
    return rng.integers(level, level + 40, (3, 48, 64, 3), dtype=np.uint8)


def test_policy_flags_a_sudden_onset_under_the_absolute_band_and_reset_clears_it():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    model = VIBPolicy(CFG).eval()
    quiet = [_images(rng, 60) for _ in range(12)]
    odd = _images(rng, 200)
    with torch.no_grad():  # a Mahalanobis score fitted on the quiet frames: they score low, the odd one high
        mu = torch.cat([model.bottleneck(model.encoder(to_input(im)[None]))[0] for im in quiet]).numpy()
    score = MahalanobisDetector.fit(np.concatenate([mu + rng.normal(0, 1e-3, mu.shape) for _ in range(20)]), 0.5)
    absolute = FunctionalBand(np.full(20, 1e12), 0.0, np.ones(20), 0.05, 5, 5)  # never flags
    onset = OnsetScore(history=5, floor=1e-9, band=FunctionalBand(np.ones(20), 1.0, np.ones(20), 0.02, 5, 5))
    policy = OODAwarePolicy(model, score, Alarm(absolute, onset), HeatmapBins())

    def step(im):
        return policy.step(Observation(images=im, pose=np.zeros(3), t=0.0))

    quiet_p = [step(im) for im in quiet[:6]]
    assert not any(p.ood for p in quiet_p) and quiet_p[0].onset == 1.0
    p = step(odd)
    level = np.median([q.score for q in quiet_p[-5:]])
    assert p.score < p.bound and p.onset == pytest.approx(p.score / level, rel=1e-6)
    assert p.onset > 2.0 and p.onset_flag and p.ood  # the onset channel alone flags it
    assert "onset" in p.describe() and "<= bound" in p.describe()
    policy.reset()
    again = step(odd)
    assert again.onset == 1.0 and not again.ood and again.t_index == 0  # no level after a reset: nothing to jump from


def test_calibrate_fits_the_onset_band_on_windows_that_restart(tmp_path, tiny_trained):
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.ood.band import chunk
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    model, calib = tiny_trained.model, tiny_trained.calib
    cfg = CalibrationConfig(detector="patch", alpha=0.2, T=20, onset_alpha=0.2, onset_history=4, debounce=1)
    result = calibrate(model, calib, cfg)
    r, o = result.report, result.band_json()["onset"]
    assert o["history"] == 4 and o["band"]["alpha"] == 0.2 and o["band"]["width"] is not None
    assert 0.0 <= r["onset_false_alarm_rate"] <= r["detector_false_alarm_rate"] <= 1.0
    result.write(tiny_trained.save(tmp_path / "m"))
    policy = OODAwarePolicy.load(tmp_path / "m")
    eps = list(iter_episodes(calib))
    series = [policy.detector.scores(model, ep.images) for ep in eps]
    # the floor is the nominal score's 25th percentile on the fitted episodes; every window's ratios start at 1
    all_s = np.concatenate(series)
    assert all_s.min() <= policy.onset.floor <= np.median(all_s)
    ratios = np.array([policy.onset.series(w) for w in chunk(series, 20)])
    assert np.all(ratios[:, 0] == 1.0) and policy.onset.band.mu[0] == pytest.approx(1.0)
    # the deployed tracker reproduces the calibration's ratios when stepped from a reset
    policy.reset()
    stepped = [policy.step(Observation(images=img, pose=np.zeros(3), t=0.0)).onset for img in eps[0].images[:8]]
    np.testing.assert_allclose(stepped, policy.onset.series(series[0][:8]), rtol=1e-4)
    # two-sided on 4 windows: a band at alpha 0.4 can fire
    off = calibrate(model, calib, CalibrationConfig(detector="vib_kl", alpha=0.4, T=20, onset_alpha=0.0, debounce=1))
    assert off.band_json()["onset"] is None and "onset_false_alarm_rate" not in off.report


def test_the_level_restarts_where_a_goal_switch_is_marked():
    from infer_bt.ood.onset import OnsetScore

    onset = OnsetScore(history=5, floor=1.0)
    scores = np.r_[np.full(10, 50.0), np.full(10, 110.0)]  # the score's level moves with a new goal at tick 10
    plain = onset.series(scores)
    restarts = np.zeros(20, bool)
    restarts[10] = True
    restarted = onset.series(scores, restarts)
    assert plain[10] == pytest.approx(2.2)  # read as a sudden onset
    assert restarted[10] == 1.0 and np.allclose(restarted[11:], 1.0)  # the new goal's level is the new reference
    assert np.array_equal(plain[:10], restarted[:10])
