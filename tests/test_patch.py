"""The patch score: per-cell Gaussians of the encoder's pooled multi-layer features, and its level bins."""

import numpy as np
import pytest
import torch

from infer_bt.ood.bins import HeatmapBins
from infer_bt.ood.features import tapped_features
from infer_bt.ood.patch import PatchGaussian
from infer_bt.policy.config import PolicyConfig
from infer_bt.policy.model import VIBPolicy


def _taps(rng, n, c=4, h=2, w=3, shift=None):
    x = rng.normal(0, 1, (n, 3, c, h, w)).astype(np.float32)
    x[:, :, 0] = 2.0 * x[:, :, 0] + 0.5 * x[:, :, 1]  # correlated channels, so the precision is not diagonal
    if shift is not None:
        x += shift
    return torch.from_numpy(x.reshape(n * 3, c, h, w))


def test_fit_matches_numpy_per_cell_and_batches_do_not_matter():
    rng = np.random.default_rng(0)
    taps = _taps(rng, 400)
    one, two = PatchGaussian.Accumulator(), PatchGaussian.Accumulator()
    one.add(taps)
    two.add(taps[:300])
    two.add(taps[300:])
    a = PatchGaussian.fit(one, (2, 3), shrinkage=0.0)
    b = PatchGaussian.fit(two, (2, 3), shrinkage=0.0)
    np.testing.assert_allclose(a.precision, b.precision, rtol=1e-4, atol=1e-5)
    cells = taps.view(400, 3, 4, 2, 3).permute(1, 3, 4, 0, 2).reshape(18, 400, 4).double().numpy()
    for cell in (0, 7, 17):
        cov = np.cov(cells[cell].T, bias=True)
        np.testing.assert_allclose(a.mean[cell], cells[cell].mean(0), atol=1e-5)
        np.testing.assert_allclose(a.precision[cell], np.linalg.inv(cov), rtol=1e-3, atol=1e-4)


def test_distance_map_is_the_mahalanobis_distance_per_cell_and_the_score_its_top_k_mean():
    rng = np.random.default_rng(1)
    acc = PatchGaussian.Accumulator()
    acc.add(_taps(rng, 300))
    g = PatchGaussian.fit(acc, (2, 3), top_k=4)
    probe = _taps(rng, 2)
    d = g.distance_map(probe)
    assert d.shape == (2, 3, 2, 3)
    x = probe.view(2, 3, 4, 2, 3).permute(0, 1, 3, 4, 2).reshape(2, 18, 4).numpy()
    for n, cell in ((0, 0), (1, 11)):
        diff = x[n, cell] - g.mean[cell]
        assert float(d.reshape(2, -1)[n, cell]) == pytest.approx(float(diff @ g.precision[cell] @ diff), rel=1e-4)
    # every cell of every frame: the packed upper-triangle pass is the full quadratic form
    diff = x.astype(np.float64) - g.mean[None]
    full = np.einsum("nlc,lcd,nld->nl", diff, g.precision.astype(np.float64), diff)
    np.testing.assert_allclose(d.reshape(2, -1), full, rtol=1e-5)
    # a non-finite feature is not hidden: its cell's distance is NaN (the step's safety check reads it)
    bad = probe.clone()
    bad[4, 1, 0, 2] = float("nan")  # frame 1, camera 1, cell (0, 2)
    d_bad = g.distance_map(bad)
    assert np.isnan(d_bad[1, 1, 0, 2]) and np.isfinite(np.delete(d_bad.ravel(), 18 + 6 * 1 + 2)).all()
    expected = np.sort(d.reshape(2, -1), 1)[:, -4:].mean(1)
    np.testing.assert_allclose(g.score(d), expected, rtol=1e-6)
    # nominal cells average about C (the dimension); a shifted region stands out in the score and in the heatmap
    nominal = g.distance_map(_taps(rng, 200)).mean()
    assert 3.0 < nominal < 5.5
    shift = np.zeros((1, 3, 4, 2, 3), np.float32)
    shift[0, 2, :, :, 1:] = 4.0  # the right camera, two columns
    hot = g.distance_map(_taps(rng, 1, shift=shift))
    assert g.score(hot)[0] > 3 * nominal
    heat = g.heatmap(hot[0], (8, 9))
    assert heat.shape == (8, 27) and heat[:, 18:].mean() > 5 * heat[:, :9].mean()
    # the same map as torch's bilinear upsampling (half-pixel centres), the convention of the Grad-CAM heatmap
    excess = torch.from_numpy(np.maximum(hot[0] - g.dim, 0)).permute(1, 0, 2).reshape(2, 9)
    ref = torch.nn.functional.interpolate(excess[None, None], size=(8, 27), mode="bilinear", align_corners=False)[0, 0]
    np.testing.assert_allclose(heat, ref.numpy(), rtol=1e-5, atol=1e-4)


def test_tapped_features_end_in_the_encoders_own_feature_map():
    cfg = PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 6, 4), seq_len=8)
    net = VIBPolicy(cfg).eval()
    x = torch.rand(2 * 3, 3, 24, 32)
    with torch.no_grad():
        fm, taps = tapped_features(net.encoder.net, x, net.fm_shape[1:])
        ref = net.encoder(x.view(2, 3, 3, 24, 32))
    torch.testing.assert_close(fm.view_as(ref), ref)
    assert taps.shape == (6, 8 + 6 + 4, *net.fm_shape[1:])
    torch.testing.assert_close(taps[:, -4:], fm)  # the last block is tapped unpooled


def test_save_and_load_round_trip(tmp_path):
    rng = np.random.default_rng(2)
    acc = PatchGaussian.Accumulator()
    acc.add(_taps(rng, 50))
    g = PatchGaussian.fit(acc, (2, 3), top_k=3)
    g.save(tmp_path / "patch.npz")
    back = PatchGaussian.load(g.to_dict(), tmp_path)
    probe = _taps(rng, 3)
    np.testing.assert_allclose(back.score(back.distance_map(probe)), g.score(g.distance_map(probe)), rtol=1e-6)
    assert back.top_k == 3 and back.grid == (2, 3)


def test_level_bins_name_one_side_only():
    bins = HeatmapBins(np.array([1.0, 1.0, 1.0]), 0.99, 0.05, "level")
    left = np.zeros((6, 9))
    left[:, :3] = 2.0
    scores, ood, side = bins.classify(left)
    assert side == "left" and list(ood) == [True, False, False] and scores[0] == pytest.approx(2.0)
    both = np.full((6, 9), 2.0)  # a black frame lights every bin: no side
    assert bins.classify(both)[2] is None and bins.classify(both)[1].all()
    assert bins.classify(np.zeros((6, 9)))[2] is None  # a nominal frame with no excess anywhere
    fitted = HeatmapBins.fit(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]]), quantile=0.5, measure="level")
    assert fitted.thresholds[0] > 0 and fitted.thresholds[2] == pytest.approx(2.0)  # floored, never zero
    assert HeatmapBins.from_dict(fitted.to_dict()).measure == "level"


def test_bin_weights_give_the_bin_masses_of_the_upsampled_map():
    from infer_bt.ood.bins import bin_masses, bin_weights, upsample_cells

    rng = np.random.default_rng(0)
    for cells_hw, image_hw in (((6, 24), (48, 64)), ((3, 12), (24, 32))):
        w = bin_weights(cells_hw, image_hw)
        for _ in range(5):
            cells = np.maximum(rng.normal(0, 3, cells_hw), 0).astype(np.float32)
            cells[:, : cells_hw[1] // 3] *= 5  # uneven bins: a wrong weight would show
            np.testing.assert_allclose(w @ cells.ravel(), bin_masses(upsample_cells(cells, image_hw)), rtol=1e-5, atol=1e-7)


def test_a_channel_subset_fits_the_marginal_gaussians_and_survives_a_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    taps = _taps(rng, 300, c=6)
    acc = PatchGaussian.Accumulator()
    acc.add(taps)
    sub = PatchGaussian.fit(acc, (2, 3), top_k=2, dims=3, seed=5)
    assert sub.dim == 3 and list(sub.channels) == sorted(sub.channels) and len(set(sub.channels)) == 3
    assert list(PatchGaussian.fit(acc, (2, 3), dims=3, seed=5).channels) == list(sub.channels)  # seeded
    assert PatchGaussian.fit(acc, (2, 3), dims=6).channels is None  # all of them: no subset
    # the same as fitting on just those channels
    only = PatchGaussian.Accumulator()
    only.add(taps[:, sub.channels])
    ref = PatchGaussian.fit(only, (2, 3), top_k=2)
    probe = _taps(rng, 2, c=6)
    np.testing.assert_allclose(sub.distance_map(probe), ref.distance_map(probe[:, sub.channels]), rtol=1e-4)
    sub.save(tmp_path / "patch.npz")
    back = PatchGaussian.load(sub.to_dict(), tmp_path)
    assert list(back.channels) == list(sub.channels)
    np.testing.assert_allclose(back.distance_map(probe), sub.distance_map(probe), rtol=1e-6)
    with pytest.raises(ValueError, match="channels"):
        PatchGaussian((2, 3), sub.mean, sub.precision, channels=np.arange(4))
