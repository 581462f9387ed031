"""The paper's external baselines: each trains on a tiny dataset and lowers its loss, scores an obviously OOD frame
above its training frames, gives recognition maps of the frame's shape (or none), and is calibrated into a model
folder without touching the detectors already there."""

import json

import numpy as np
import pytest
import torch

from infer_bt.ood.baselines import BASELINES, NET_OF, BaselineConfig, load_baselines
from infer_bt.ood.baselines.checkpoint import file_name
from infer_bt.ood.detector import DETECTORS
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.robot import Observation
from infer_bt.training.baselines import BaselineTraining, demonstration_frames, save_baseline, train_baseline
from infer_bt.training.calibrate import add_to_folder, calibrate, calibrate_baselines
from infer_bt.training.calibration_config import CalibrationConfig

TINY = {"image": (24, 32), "flow_dims": 8, "flow_hidden": (32, 32), "flow_transforms": 2, "rnd_channels": (8, 8)}
RECOGNISES = {"ae", "vae_r", "vae_kl"}


@pytest.fixture
def folder(tmp_path, tiny_trained):
    """A tiny calibrated model folder with every baseline net trained into it (a few epochs each)."""
    root = tmp_path / "tr"
    frames = demonstration_frames(root, every=1)
    out = tiny_trained.save(tmp_path / "m")
    metrics = {}
    for net in ("flow", "rnd", "ae", "vae"):
        trained, m = train_baseline(frames, BaselineConfig(net, **TINY), BaselineTraining(epochs=4, batch=8, lr=3e-3))
        save_baseline(out / file_name(net), trained, m, root, BaselineTraining())
        metrics[net] = m
    cfg = CalibrationConfig(detector="patch", alpha=0.4, T=20, debounce=1)
    calibrate(tiny_trained.model, tiny_trained.calib, cfg).write(out)
    return out, frames, metrics, tiny_trained


@pytest.mark.parametrize("net", ["flow", "rnd", "ae", "vae"])
def test_each_baseline_lowers_its_loss(folder, net):
    _, _, metrics, _ = folder
    loss = metrics[net]["fit_loss"]  # on its training frames, before training and after each epoch
    assert len(loss) == 5 and np.isfinite(loss).all() and np.isfinite(metrics[net]["val_loss"]).all()
    assert loss[-1] < loss[0]


@pytest.mark.parametrize("name", BASELINES)
def test_an_obviously_ood_frame_scores_above_the_training_frames(folder, name):
    out, frames, _, tiny = folder
    det = load_baselines(out, [name])[name]
    assert type(det) is DETECTORS[name]
    images = frames["train"][0][:40]
    nominal = det.scores(tiny.model, images)
    # saturated magenta and cyan frames: no world's palette has anything like them
    ood = np.zeros((2, *images.shape[1:]), np.uint8)
    ood[0, ..., 0], ood[0, ..., 2], ood[1, ..., 1], ood[1, ..., 2] = 255, 255, 255, 255
    assert np.isfinite(nominal).all()
    assert det.scores(tiny.model, ood).min() > nominal.max()


@pytest.mark.parametrize("name", BASELINES)
def test_calibrated_baselines_step_with_maps_of_the_frame_shape(folder, name):
    out, frames, _, tiny = folder
    before = json.loads((out / "band.json").read_text())
    done, report = calibrate_baselines(tiny.model, tiny.calib, load_baselines(out, [name]),
                                       CalibrationConfig.from_dict(before["calibration"]))
    add_to_folder(out, done, report)
    after = json.loads((out / "band.json").read_text())
    for key in ("band", "bins", "score", "onset"):  # the default detector is untouched
        assert after[key] == before[key]
    assert after["detectors"]["vib_kl"] == before["detectors"]["vib_kl"]
    policy = OODAwarePolicy.load(out, name)
    assert policy.detector_name == name and policy.alarm.change is None  # calibrated as the paper's baselines are
    for images in (frames["val"][0][0], np.zeros((3, 24, 32, 3), np.uint8)):  # a camera frame and a blackout
        policy.reset()
        p = policy.step(Observation(images=images, pose=np.zeros(3), t=0.0))
        assert p.heatmap.shape == (24, 96) and np.isfinite(p.heatmap).all() and np.isfinite(p.score)
        if name in RECOGNISES:
            assert p.heatmap.max() > 0
        else:  # no recognition: no bin is ever OOD, so the informed tree has no side and backtracks
            assert not p.heatmap.any() and not any(p.bin_ood) and p.side is None


def test_vae_r_and_vae_kl_share_one_net_and_rnd_reads_the_policys_action(folder):
    out, frames, _, tiny = folder
    found = load_baselines(out)
    assert set(found) == set(BASELINES)
    assert found["vae_r"].net is found["vae_kl"].net and NET_OF["vae_kl"] == "vae"
    rnd = found["rnd"]
    x = torch.as_tensor(frames["train"][0][:4]).movedim(-1, -3).float() / 255
    small = rnd.small(x)
    a = torch.zeros(4, 2)
    assert not torch.allclose(rnd.frame_scores(small, a), rnd.frame_scores(small, a + 1.0))


def test_calibrate_fits_the_baselines_it_is_given(folder):
    out, _, _, tiny = folder
    cfg = CalibrationConfig(detector="patch", alpha=0.4, T=20, debounce=1)
    result = calibrate(tiny.model, tiny.calib, cfg, baselines=load_baselines(out, ["ae", "flow"]))
    assert {"ae", "flow"} <= set(result.detectors)
    assert result.band_json()["detectors"]["ae"]["detector"] == {"kind": "ae", "file": "baseline_ae.pt"}


def test_train_baseline_refuses_an_unknown_kind_and_a_folder_without_a_calibration(run_cli, tmp_path, tiny_trained):
    code, _, err = run_cli("train-baseline", "gan", "--data", tmp_path / "tr", "--out", tmp_path / "m")
    assert code == 2 and "KINDS: 'gan' is not one of" in err
    bare = tiny_trained.save(tmp_path / "bare")
    code, _, err = run_cli("train-baseline", "ae", "--data", tmp_path / "tr", "--out", bare, "--calibration",
                           tiny_trained.calib)
    assert code == 2 and "calibrate the folder first" in err and len(err.strip().splitlines()) == 1


def test_train_baseline_trains_and_adds_calibrated_entries_from_the_command_line(run_cli, folder):
    out, _, _, tiny = folder
    before = json.loads((out / "band.json").read_text())
    code, o, err = run_cli("train-baseline", "ae,vae_kl", "--data", out.parent / "tr", "--out", out, "--epochs", "1",
                           "--every", "2", "--calibration", tiny.calib)
    assert code == 0, err
    after = json.loads((out / "band.json").read_text())
    assert {"ae", "vae_kl"} <= set(after["detectors"]) and after["band"] == before["band"]
    assert "added ae, vae_kl" in o
    ckpt = torch.load(out / "baseline_vae.pt", weights_only=False)
    assert ckpt["config"]["image"] == [24, 32] and ckpt["train"]["epochs"] == 1  # the policy's image, the options
