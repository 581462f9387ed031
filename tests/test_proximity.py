"""The proximity net and score: its training frames, that it learns, the fused score, and calibration end to end."""

import numpy as np
import pytest
import torch

from infer_bt.ood.features import tapped_features
from infer_bt.ood.proximity import ProximityConfig, ProximityNet, ProximityScore
from infer_bt.robot import Observation
from infer_bt.sim.render import CameraRig
from infer_bt.training.calibration_config import CalibrationConfig
from infer_bt.training.proximity import proximity_frames, train_proximity

RIG = CameraRig(width=32, height=24)
CFG = ProximityConfig(channels=(8, 8, 8), image=(24, 32))


@pytest.fixture(scope="module")
def frames():
    return proximity_frames(2, seed=3, steps=60, every=6, length_m=20.0, rig=RIG)


def test_frames_pair_each_pose_with_placed_objects_nearby_and_are_seeded(frames):
    images, labels = frames
    assert images.shape[1:] == (3, 24, 32, 3) and labels.shape[1:] == (3, 3, 4) and len(images) == len(labels)
    nominal, placed = labels[0::2].astype(float), labels[1::2].astype(float)
    # objects dropped 0.35-3 m around the robot make some cell nearer, never farther
    assert (placed.max(axis=(1, 2, 3)) >= nominal.max(axis=(1, 2, 3)) - 1e-3).all()
    assert placed.reshape(len(placed), -1).max(1).mean() > nominal.reshape(len(nominal), -1).max(1).mean() + 0.1
    again = proximity_frames(2, seed=3, steps=60, every=6, length_m=20.0, rig=RIG)
    assert np.array_equal(again[0], images) and np.array_equal(again[1], labels)
    other = proximity_frames(1, seed=4, steps=60, every=6, length_m=20.0, rig=RIG)
    assert not np.array_equal(other[0], images[: len(other[0])])


def test_the_net_learns_inverse_depth_and_training_is_deterministic(frames):
    images, labels = frames
    net, m = train_proximity(images, labels, CFG, epochs=6, seed=0, batch=16, threads=1, val_frames=4)
    h = m["history"]
    assert h[-1]["train_mse"] < h[0]["train_mse"] and np.isfinite(h[-1]["val_mse"])
    assert net.grid == (3, 4) and net.cells(torch.zeros(2, 3, 3, 24, 32)).shape == (2, 3, 3, 4)
    again, _ = train_proximity(images, labels, CFG, epochs=6, seed=0, batch=16, threads=1, val_frames=4)
    for a, b in zip(net.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)


def test_fused_score_adds_only_what_is_nearer_than_usual():
    net = ProximityNet(CFG)
    rng = np.random.default_rng(0)
    est = rng.normal(0.5, 0.1, (400, 3, 3, 4)).astype(np.float32)
    patch = rng.normal(100, 10, 400)
    ps = ProximityScore.fit(net, est, patch)
    z = ps.standardise(est)
    zmax = z.reshape(400, -1).max(1)
    assert ps.offset == pytest.approx(float(zmax.mean()), rel=1e-4)
    assert ps.weight == pytest.approx(np.std(patch) / float(zmax.std()), rel=1e-3)
    fused = ps.fuse(np.full(400, 100.0), ps.excess(z))
    assert np.all(fused >= 100.0) and np.all((fused > 100.0) == (zmax > ps.offset))
    near = z.copy()
    near[0, 2, 1, 1] = 10.0  # one cell much nearer than any nominal frame
    assert ps.fuse(np.array([100.0]), ps.excess(near[:1]))[0] == pytest.approx(100.0 + ps.weight * (10.0 - ps.offset), rel=1e-5)
    excess = ps.excess(near[:1])
    assert excess[0, 2, 1, 1] == excess.max() and (excess >= 0).all()


def test_calibrated_proximity_score_loads_and_the_step_matches_the_batch(tmp_path, tiny_trained, frames):
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.ood.policy import OODAwarePolicy
    from infer_bt.training.calibrate import calibrate
    from infer_bt.training.proximity import save_proximity

    net, m = train_proximity(*frames, CFG, epochs=2, seed=0, batch=16, threads=1, val_frames=4)
    folder = tiny_trained.save(tmp_path / "m")
    save_proximity(folder / "proximity.pt", net, m, {"episodes": 2, "seed": 3})
    cfg = CalibrationConfig(detector="proximity", alpha=0.4, T=20, seed=0, onset_source="patch", debounce=1, onset_alpha=0.4)
    with pytest.raises(ValueError, match="proximity net"):
        calibrate(tiny_trained.model, tiny_trained.calib, cfg)
    result = calibrate(tiny_trained.model, tiny_trained.calib, cfg, proximity=net)
    assert result.default == "proximity" and set(result.detectors) == {"vib_kl", "mahalanobis", "patch", "proximity"}
    result.write(folder)
    policy = OODAwarePolicy.load(folder)
    assert policy.detector_name == "proximity" and set(policy.calibrated_detectors()) >= {"patch", "proximity"}
    assert policy.detector.shared_pass(policy.model) is not None  # same block shapes: the step runs both nets in one
    ep = next(iter(iter_episodes(tiny_trained.calib)))  # conv stack, the batch path runs them apart — and they agree
    scores = {n: d.scores(tiny_trained.model, ep.images) for n, d in policy.calibrated_detectors().items()}
    assert (scores["proximity"] >= scores["patch"] - 1e-4).all()  # the proximity term only adds
    stepped, kls = [], []
    for img in ep.images[:5]:
        policy.reset()
        p = policy.step(Observation(images=img, pose=np.zeros(3), t=0.0))
        stepped.append(p.score)
        kls.append(p.kl)
        assert p.heatmap.shape == (24, 96) and np.isfinite(p.heatmap).all()
    np.testing.assert_allclose(stepped, scores["proximity"][:5], rtol=1e-4)
    np.testing.assert_allclose(kls, scores["vib_kl"][:5], rtol=1e-4)  # the step's numpy KL is the model's
    # onset_source="patch": the onset channel reads the appearance part (the patch score), not the fused score
    assert policy.onset is not None and policy.onset.source == "patch"
    policy.reset()
    p = policy.step(Observation(images=ep.images[0], pose=np.zeros(3), t=0.0))
    p = policy.step(Observation(images=ep.images[1], pose=np.zeros(3), t=0.1))
    assert p.onset_input == pytest.approx(float(scores["patch"][1]), rel=1e-4)
    assert p.onset == pytest.approx(p.onset_input / max(float(scores["patch"][0]), policy.onset.floor), rel=1e-4)


@pytest.mark.parametrize("head", ["pointwise", "conv3"])
def test_shared_pass_equals_the_two_nets_run_apart(head):
    from infer_bt.ood.fast_path import SharedPass
    from infer_bt.policy.config import PolicyConfig
    from infer_bt.policy.model import VIBPolicy

    torch.manual_seed(0)
    policy_net = VIBPolicy(PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 8, 8), seq_len=8)).encoder.net
    prox = ProximityNet(ProximityConfig(channels=(8, 8, 8), image=(24, 32), head=head))
    shared = SharedPass(policy_net, prox)
    contiguous = torch.rand(5, 3, 24, 32)
    # channels-last, as camera images come (the compiled ELU + pooling pass), and contiguous (the plain pooling)
    for x in (contiguous.contiguous(memory_format=torch.channels_last), contiguous):
        with torch.no_grad():
            fm, taps, prox_features = shared.pooled(x, (3, 4))
            estimate = shared.estimate(prox_features)
            np.testing.assert_allclose(estimate, prox(x).numpy(), rtol=1e-5, atol=1e-5)
            y = x
            for layer in policy_net:
                y = layer(y)
            torch.testing.assert_close(fm, y, rtol=1e-5, atol=1e-6)
            _, separate = tapped_features(policy_net, x, (3, 4))
            torch.testing.assert_close(taps, separate, rtol=1e-5, atol=1e-6)
    assert not SharedPass.compatible(policy_net, ProximityNet(ProximityConfig(channels=(8, 8, 16), image=(24, 32))))


@pytest.mark.parametrize("head", ["pointwise", "conv3"])
def test_the_numpy_head_equals_the_torch_head(head):
    from infer_bt.ood.fast_path import NumpyHead

    torch.manual_seed(1)
    net = ProximityNet(ProximityConfig(channels=(8, 8, 8), image=(24, 32), head=head)).eval()
    numpy_head = NumpyHead(net)
    for n in (1, 3, 4):  # the buffers follow the batch size
        a = torch.randn(n, 8, 3, 4)
        with torch.no_grad():
            expected = net.from_features(a).numpy()
        got = numpy_head(a.numpy())
        assert got.shape == (n, 3, 4) and got.dtype == np.float32
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    # the ELU is exact at and around zero
    np.testing.assert_allclose(NumpyHead._elu(np.array([-3.0, -1e-6, 0.0, 1e-6, 2.0], np.float32)),
                               torch.nn.functional.elu(torch.tensor([-3.0, -1e-6, 0.0, 1e-6, 2.0])).numpy(), rtol=1e-6)



def test_the_compiled_elu_equals_torchs_in_place_in_every_layout():
    from infer_bt.ood.fast_path import elu_

    sweep = np.concatenate([np.linspace(-100, 5, 200_001), [0.0, -0.0, 1e-30, -1e-30, np.inf, -np.inf]]).astype(np.float32)
    expected = torch.nn.functional.elu(torch.from_numpy(sweep)).numpy()
    got = elu_(sweep.copy())
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7)
    assert np.isnan(elu_(np.array([np.nan], np.float32)))[0]  # a NaN feature stays visible
    x = torch.randn(2, 8, 6, 5)
    for t in (x.clone(), x.clone().contiguous(memory_format=torch.channels_last)):  # the convs give channels-last maps
        ptr = t.data_ptr()
        out = elu_(t)
        assert out.data_ptr() == ptr  # in place
        torch.testing.assert_close(out, torch.nn.functional.elu(x), rtol=0, atol=1e-7)
    from infer_bt.ood.fast_path import elu_pool_

    with pytest.raises(ValueError, match="channels"):  # the compiled pass does not check bounds: the wrapper does
        elu_pool_(x.clone().contiguous(memory_format=torch.channels_last), 9, np.zeros((2, 9, 3, 5), np.float32), 0)
    odd = x.transpose(1, 2)  # neither layout: the library's ELU, same values
    torch.testing.assert_close(elu_(odd), torch.nn.functional.elu(odd), rtol=0, atol=0)
    np.testing.assert_allclose(elu_(x.double().numpy()), torch.nn.functional.elu(x.double()).numpy(), rtol=1e-12)


def test_a_downsampled_net_keeps_the_cell_grid_and_runs_apart_from_the_encoder():
    from infer_bt.ood.fast_path import SharedPass
    from infer_bt.policy.config import PolicyConfig
    from infer_bt.policy.model import VIBPolicy

    half = ProximityNet(ProximityConfig(channels=(8, 8), image=(24, 32), downsample=2))
    assert half.grid == ProximityNet(CFG).grid == (3, 4)
    assert half.cells(torch.rand(2, 3, 3, 24, 32)).shape == (2, 3, 3, 4)
    policy_net = VIBPolicy(PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 8), seq_len=8)).encoder.net
    assert not SharedPass.compatible(policy_net, half)  # same blocks, different input: no shared conv calls
    with pytest.raises(ValueError, match="head"):
        ProximityConfig(head="dense")
    old = ProximityConfig.from_dict({"channels": [16, 32, 32], "image": [48, 64], "cap": 2.0})
    assert old.head == "conv3" and old.downsample == 1  # checkpoints from before these options load as they were


def test_the_compiled_frame_tail_equals_the_numpy_composition():
    from infer_bt.ood.bins import bin_weights
    from infer_bt.ood.patch import PatchGaussian

    rng = np.random.default_rng(4)
    net = ProximityNet(CFG)
    ps = ProximityScore.fit(net, rng.normal(0.5, 0.1, (300, 3, 3, 4)).astype(np.float32), rng.normal(100, 10, 300))
    g = PatchGaussian((3, 4), np.zeros((36, 6), np.float32), np.tile(np.eye(6, dtype=np.float32), (36, 1, 1)), top_k=5)
    weights = bin_weights((3, 12), (24, 48))
    for near in (False, True):
        dmap = rng.gamma(6.0, 1.0, (1, 3, 3, 4)).astype(np.float32)
        est = rng.normal(0.5, 0.1, (1, 3, 3, 4)).astype(np.float32)
        if near:
            est[0, 2, 1, 1] = 3.0  # one cell much nearer than any nominal frame
        fused, patch, cells, masses = ps.frame(dmap[0], est[0], g.top_k, g.dim, weights)
        excess = ps.excess(ps.standardise(est))
        assert patch == g.score(dmap)[0] and fused == ps.fuse(g.score(dmap), excess)[0]
        if near:
            assert fused > patch + ps.weight  # the near cell's excess is in the fused score
        np.testing.assert_array_equal(cells, g.cell_map(dmap[0], excess[0]))
        np.testing.assert_allclose(masses, weights @ cells.ravel(), rtol=1e-12)
