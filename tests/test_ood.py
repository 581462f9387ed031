"""VIB KL, fused Grad-CAM, the conformal band and the heatmap bins."""

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from infer_bt.ood.alarm import Alarm
from infer_bt.ood.band import (
    FunctionalBand,
    chunk,
    conformal_rank,
    conformal_width,
    sustained,
)
from infer_bt.ood.bins import HeatmapBins, bin_masses
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.ood.posterior import MahalanobisDetector, VIBKLDetector
from infer_bt.policy.config import PolicyConfig
from infer_bt.policy.model import VIBPolicy, kl_divergence, to_input
from infer_bt.robot import Observation

CFG = PolicyConfig(image=(48, 64), latent=16, hidden=32, channels=(8, 16, 16))


def _policy(seed=0):
    torch.manual_seed(seed)
    band = FunctionalBand(np.full(10, 5.0), 1.0, np.ones(10), 0.05, 5, 5)
    return OODAwarePolicy(VIBPolicy(CFG), VIBKLDetector(), Alarm(band), HeatmapBins())


def _obs(rng):
    return Observation(images=rng.integers(0, 255, (3, 48, 64, 3), dtype=np.uint8), pose=np.zeros(3), t=0.0)


def test_closed_form_kl_matches_monte_carlo():
    torch.manual_seed(0)
    mu, logvar = torch.randn(4, 8), torch.randn(4, 8) * 0.5
    z = mu + torch.randn(200000, 4, 8) * torch.exp(0.5 * logvar)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros(8), torch.ones(8))
    mc = (q.log_prob(z) - p.log_prob(z)).sum(-1).mean(0)
    torch.testing.assert_close(kl_divergence(mu, logvar), mc, rtol=0.02, atol=0.02)
    # the same formula on numpy arrays (the features step) gives the same numbers
    np.testing.assert_allclose(kl_divergence(mu.numpy(), logvar.numpy()), kl_divergence(mu, logvar).numpy(), rtol=1e-6)


def test_fused_gradcam_equals_a_hooks_reference():
    policy = _policy()
    obs = _obs(np.random.default_rng(1))
    ours = policy.step(obs).heatmap
    # reference: ordinary autograd from the input, activations and gradients captured with hooks
    model = VIBPolicy(CFG)
    model.load_state_dict(policy.model.state_dict())
    store = {}

    def fwd_hook(module, inp, out):
        store["a"] = out
        out.register_hook(lambda g: store.__setitem__("g", g))

    handle = model.encoder.net.register_forward_hook(fwd_hook)
    x = to_input(obs.images)[None, None]
    _, mu, logvar, _ = model(x)
    kl_divergence(mu, logvar).sum().backward()
    handle.remove()
    a, g = store["a"], store["g"]  # [3, C, h, w] per camera
    a_f, g_f = torch.cat(list(a), -1), torch.cat(list(g), -1)
    cam = F.relu((g_f.mean((1, 2))[:, None, None] * a_f).sum(0))
    ref = F.interpolate(cam[None, None], size=(48, 192), mode="bilinear", align_corners=False)[0, 0].detach().numpy()
    assert ours.shape == (48, 192) and ref.max() > 0
    np.testing.assert_allclose(ours, ref, atol=1e-5, rtol=1e-5)


def test_one_forward_per_step_and_no_hooks_left():
    policy = _policy()
    calls = []
    h = policy.model.encoder.register_forward_hook(lambda *a: calls.append(1))
    p = policy.step(_obs(np.random.default_rng(2)))
    h.remove()
    assert len(calls) == 1
    assert not policy.model.encoder._forward_hooks and not policy.model.encoder.net._forward_hooks
    assert np.isfinite(p.kl) and p.score == p.kl and p.bound == 6.0 and p.ood == (p.kl > 6.0) and p.t_index == 0
    assert policy.step(_obs(np.random.default_rng(3))).t_index == 1
    policy.reset()
    assert policy.step(_obs(np.random.default_rng(3))).t_index == 0


def test_black_frame_gives_finite_kl_and_heatmap_and_no_side():
    p = _policy().step(Observation(images=np.zeros((3, 48, 64, 3), np.uint8), pose=np.zeros(3), t=0.0))
    assert np.isfinite(p.kl) and np.all(np.isfinite(p.heatmap))
    assert p.side is None and not p.bin_ood.any()


def test_vib_loss_decreases_on_a_tiny_dataset(tmp_path):
    from infer_bt.data.collect import collect
    from infer_bt.policy.config import TrainConfig
    from infer_bt.policy.train import load_checkpoint, save_checkpoint, train
    from infer_bt.sim.render import CameraRig

    collect(tmp_path / "d", episodes=3, seed=0, steps=40, rig=CameraRig(width=32, height=24), length_m=20.0)
    cfg = PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 8, 8), seq_len=8, beta=1e-3)
    model, metrics = train(tmp_path / "d", cfg, TrainConfig(epochs=6, batch=8, lr=3e-3, threads=1), seed=0)
    h = metrics["history"]
    assert h[-1]["loss"] < 0.7 * h[0]["loss"]
    save_checkpoint(tmp_path / "m.pt", model, tmp_path / "d", TrainConfig(), 0, metrics)
    loaded, ckpt = load_checkpoint(tmp_path / "m.pt")
    assert ckpt["config"]["latent"] == 8 and ckpt["data"]["digest"] and ckpt["code_version"]
    x = torch.rand(1, 2, 3, 3, 24, 32)
    torch.testing.assert_close(loaded(x)[0], model.eval()(x)[0])
    # same seed, same model
    again, _ = train(tmp_path / "d", cfg, TrainConfig(epochs=1, batch=8, lr=3e-3, threads=1), seed=0)
    first, _ = train(tmp_path / "d", cfg, TrainConfig(epochs=1, batch=8, lr=3e-3, threads=1), seed=0)
    for a, b in zip(again.state_dict().values(), first.state_dict().values()):
        torch.testing.assert_close(a, b)



def test_depth_head_learns_the_proximity_labels_and_is_kept_in_the_checkpoint(tmp_path):
    from infer_bt.data.collect import collect
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.policy.config import TrainConfig
    from infer_bt.policy.train import load_checkpoint, save_checkpoint, train
    from infer_bt.sim.render import CameraRig

    collect(tmp_path / "d", episodes=3, seed=0, steps=40, rig=CameraRig(width=32, height=24), length_m=20.0, depth=True)
    ep = next(iter(iter_episodes(tmp_path / "d")))
    assert ep.inv_depth is not None and ep.inv_depth.shape == (len(ep), 3, 3, 4)  # the 24x32 encoder's 3x4 grid
    cfg = PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 8, 8), seq_len=8, depth_weight=1.0)
    model, metrics = train(tmp_path / "d", cfg, TrainConfig(epochs=30, batch=8, lr=3e-3, threads=1), seed=0)
    h = metrics["history"]
    assert h[-1]["depth"] < 0.75 * h[0]["depth"]  # the head learns (one optimiser step per epoch on this tiny set)
    x = to_input(ep.images[None])
    with torch.no_grad():
        depth = model.eval()(x, with_depth=True)[-1][0].numpy()
    assert depth.shape == ep.inv_depth.shape and np.isfinite(depth).all()
    save_checkpoint(tmp_path / "m.pt", model, tmp_path / "d", TrainConfig(), 0, metrics)
    loaded, ckpt = load_checkpoint(tmp_path / "m.pt")
    assert ckpt["config"]["depth_weight"] == 1.0 and loaded.depth_head is not None
    with pytest.raises(ValueError, match="no depth head"):
        VIBPolicy(PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 8, 8)))(x, with_depth=True)

def test_conformal_rank_arithmetic():
    assert conformal_rank(19, 0.05) == 19
    assert conformal_rank(39, 0.05) == 38
    assert conformal_rank(10, 0.05) == 11  # > n
    assert conformal_width(np.arange(1, 20), 0.05) == 19
    assert conformal_width(np.arange(1, 40), 0.05) == 38
    assert conformal_width(np.arange(10), 0.05) == math.inf  # too few: infinite, not clipped
    band = FunctionalBand.fit(np.zeros((12, 5)), 0.05)
    assert not band.finite and band.bound(0) == math.inf


def test_band_coverage_on_a_known_process():
    rng = np.random.default_rng(0)
    T, alpha = 30, 0.1
    t = np.arange(T)

    def draw(n):  # AR(1) noise around a time-varying mean
        e = np.zeros((n, T))
        for i in range(1, T):
            e[:, i] = 0.7 * e[:, i - 1] + rng.normal(0, 1, n)
        return 5 + np.sin(t / 5.0) + e

    covered = []
    for _ in range(200):
        band = FunctionalBand.fit(draw(60), alpha, rng=rng)
        test = draw(1)[0]
        covered.append(bool(np.all(test <= band.bounds())))
    assert np.mean(covered) >= 1 - alpha - 0.05  # conformal: coverage ≥ 1 − α up to sampling error
    mod = FunctionalBand.fit(draw(60), alpha, modulated=True, rng=rng)
    assert mod.kind == "modulated" and np.isfinite(mod.bounds()).all()


def test_sustained_counts_only_runs_of_n_ticks():
    flags = np.array([[1, 1, 0, 1, 1, 1, 0], [1, 0, 1, 0, 1, 0, 1]], bool)
    np.testing.assert_array_equal(sustained(flags, 1), flags)
    np.testing.assert_array_equal(sustained(flags, 3), [[0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 0, 0]])
    assert sustained(flags, 2).any(1).tolist() == [True, False]


def test_debounced_band_covers_the_debounced_detector_and_is_tighter():
    rng = np.random.default_rng(1)
    T, alpha, run = 30, 0.1, 3

    def draw(n):  # AR(1) noise around a time-varying mean
        e = np.zeros((n, T))
        for i in range(1, T):
            e[:, i] = 0.6 * e[:, i - 1] + rng.normal(0, 1, n)
        return 3 + np.cos(np.arange(T) / 4.0) + e

    alarms, tighter = [], []
    for _ in range(200):
        cal = draw(60)
        band = FunctionalBand.fit(cal, alpha, rng=np.random.default_rng(0), run=run)
        plain = FunctionalBand.fit(cal, alpha, rng=np.random.default_rng(0))
        tighter.append(band.width <= plain.width)
        alarms.append(bool(band.alarms(draw(1))[0]))
    assert all(tighter) and np.mean(alarms) <= alpha + 0.05  # the guarantee is for alarms of `run` ticks
    # a window a single tick over the bound is no alarm for it, `run` ticks over are
    w = np.tile(band.bounds() - 1.0, (2, 1))
    w[0, 10] += 2.0
    w[1, 10:13] += 2.0
    assert band.alarms(w).tolist() == [False, True] and band.run == run
    back = FunctionalBand.from_dict(band.to_dict())
    assert back.run == run and back.width == band.width
    legacy = {k: v for k, v in band.to_dict().items() if k != "run"}
    assert FunctionalBand.from_dict(legacy).run == 1  # band files from before debouncing: every tick an alarm
    with pytest.raises(ValueError, match="run"):
        FunctionalBand.fit(draw(10), alpha, run=0)


def test_chunking_restarts_the_time_index():
    windows = chunk([np.arange(250.0), np.arange(120.0)], 100)
    assert windows.shape == (3, 100) and windows[1, 0] == 100 and windows[2, 0] == 0


@pytest.mark.parametrize(
    "cols,side,ood",
    [((0,), "left", [True, False, False]), ((2,), "right", [False, False, True]), ((1,), None, [False, True, False]),
     ((0, 2), None, [True, False, True])],
)
def test_bins_on_synthetic_heatmaps(cols, side, ood):
    bins = HeatmapBins(thresholds=np.array([0.45, 0.45, 0.45]))
    h = np.full((12, 90), 0.05)
    for c in cols:
        h[:, c * 30 : (c + 1) * 30] = 1.0
    scores, bin_ood, got_side = bins.classify(h)
    assert got_side == side and bin_ood.tolist() == ood and scores.shape == (3,)


def test_flat_and_empty_heatmaps_localise_nothing():
    bins = HeatmapBins(thresholds=np.array([0.2, 0.2, 0.2]))  # any bin would pass on share alone
    for h in (np.ones((12, 90)), np.zeros((12, 90))):
        scores, ood, side = bins.classify(h)
        assert side is None and not ood.any()


def test_bins_fit_per_bin_quantiles():
    rng = np.random.default_rng(0)
    masses = np.abs(rng.normal([1.0, 0.2, 1.2], 0.1, (500, 3)))
    fit = HeatmapBins.fit(masses, quantile=0.95)
    share = masses / masses.sum(1, keepdims=True)
    np.testing.assert_allclose(fit.thresholds, np.quantile(share, 0.95, axis=0))
    assert np.allclose(bin_masses(np.ones((4, 9))), 1.0)


def test_auroc_matches_pairwise_counting():
    from infer_bt.evaluation.ood_report import auroc, roc_curve

    rng = np.random.default_rng(0)
    neg = np.round(rng.normal(0, 1, 200), 1)  # rounding makes ties
    pos = np.round(rng.normal(1, 1, 150), 1)
    pairs = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    assert auroc(neg, pos) == pytest.approx(pairs)
    assert auroc(neg, neg + 100) == 1.0 and auroc(neg + 100, neg) == 0.0
    fpr, tpr = roc_curve(neg, pos)
    assert np.trapezoid(tpr, fpr) == pytest.approx(pairs, abs=1e-9)


def test_mahalanobis_score_flags_what_is_far_from_nominal_and_drives_the_heatmap():
    rng = np.random.default_rng(0)
    mu = rng.normal(0, 1, (4000, 6)) * np.array([1, 2, 0.5, 1, 1, 3])
    sc = MahalanobisDetector.fit(mu, shrinkage=0.0)
    d_in = sc.score(torch.tensor(mu[:200], dtype=torch.float32), None).numpy()
    assert abs(d_in.mean() - 6.0) < 0.6  # chi-square with 6 dof on nominal data
    far = torch.tensor([[0, 0, 3.0, 0, 0, 0]], dtype=torch.float32)  # 6 sigma on a narrow axis
    assert sc.score(far, None).item() > 30
    again = MahalanobisDetector.from_dict(sc.to_dict(), None)
    torch.testing.assert_close(again.score(far, None), sc.score(far, None))
    policy = _policy()
    policy.detector = MahalanobisDetector.fit(rng.normal(0, 0.1, (500, CFG.latent)))
    p = policy.step(_obs(rng))
    assert p.score != p.kl and np.isfinite(p.score) and p.heatmap.shape == (48, 192)


def test_calibrate_writes_a_band_that_loads(tmp_path, tiny_trained):
    import json

    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.calibration_config import CalibrationConfig

    model = tiny_trained.model
    # alpha 0.4: the two-sided KL band needs ceil(5 * 0.8) = 4 of its 4 windows per side (at 0.2 it could never fire)
    result = calibrate(model, tiny_trained.calib, CalibrationConfig(detector="mahalanobis", alpha=0.4, T=20, debounce=1))
    r = result.report
    assert r["n_fit_windows"] == 8 and r["n_heldout_windows"] == 4  # 6 episodes x 2 windows, 30 % held out
    cal = result.band_json()
    assert cal["score"]["kind"] == "mahalanobis" and len(cal["bins"]["thresholds"]) == 3
    assert set(cal["bands"]) == set(cal["scores"]) == {"kl", "mahalanobis", "patch"}
    assert set(cal["detectors"]) == {"vib_kl", "patch"}  # every other detector, complete, for --detector
    tiny_trained.save(tmp_path / "m")
    result.write(tmp_path / "m")
    json.loads((tmp_path / "m" / "band.json").read_text())  # plain JSON: the patch arrays went to patch.npz
    policy = OODAwarePolicy.load(tmp_path / "m")
    p = policy.step(Observation(images=np.zeros((3, 24, 32, 3), np.uint8), pose=np.zeros(3), t=0.0))
    assert policy.detector_name == "mahalanobis" and np.isfinite(p.score) and p.bound == pytest.approx(policy.band.bound(0))
    assert set(policy.calibrated_detectors()) == {"vib_kl", "mahalanobis", "patch"}
    other = OODAwarePolicy.load(tmp_path / "m", "patch")  # another calibrated detector, from the same folder
    assert other.detector_name == "patch" and other.bins.measure == "level"
    with pytest.raises(ValueError, match="no calibrated detector 'proximity'"):
        OODAwarePolicy.load(tmp_path / "m", "proximity")
    # the same data calibrated for the patch score: level bins, arrays beside band.json, and the calibration's own
    # nominal series is what the loaded policy scores
    result = calibrate(model, tiny_trained.calib, CalibrationConfig(detector="patch", alpha=0.2, T=20, debounce=1))
    assert result.default == "patch" and result.band_json()["bins"]["measure"] == "level"
    assert "vib_kl" not in result.detectors and "never fire" in result.report["skipped"]["vib_kl"]
    result.write(tmp_path / "m")
    policy = OODAwarePolicy.load(tmp_path / "m")
    from infer_bt.data.episodes import iter_episodes

    ep = next(iter(iter_episodes(tiny_trained.calib)))
    batch = policy.detector.scores(model, ep.images)
    stepped = []
    for img in ep.images[:5]:
        stepped.append(policy.step(Observation(images=img, pose=np.zeros(3), t=0.0)).score)
    np.testing.assert_allclose(stepped, batch[:5], rtol=1e-4)
