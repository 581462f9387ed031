"""The OOD report and the closed-loop drive, end to end on a tiny model (contract keys, not quality)."""

import numpy as np
import pytest

from infer_bt.data.collect import collect
from infer_bt.evaluation.closed_loop import drive_policy
from infer_bt.evaluation.ood_report import TYPES, build_report, write_plots
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.policy.config import PolicyConfig, TrainConfig
from infer_bt.policy.train import save_checkpoint, train
from infer_bt.sim.render import CameraRig
from infer_bt.training.calibrate import calibrate
from infer_bt.training.calibration_config import CalibrationConfig


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    rig = CameraRig(width=32, height=24)
    collect(d / "tr", episodes=3, seed=0, steps=30, rig=rig, length_m=20.0)
    collect(d / "cal", episodes=4, seed=0, steps=20, rig=rig, length_m=20.0, split="calibration")
    cfg = PolicyConfig(latent=8, hidden=16, channels=(8, 8, 8), seq_len=8)
    model, metrics = train(d / "tr", cfg, TrainConfig(epochs=1, batch=4, threads=1), seed=0)
    assert model.cfg.image == (24, 32)  # taken from the dataset's rig, not the config default
    save_checkpoint(d / "m" / "policy.pt", model, d / "tr", TrainConfig(), 0, metrics)
    # 3 calibration windows: a band at alpha 0.5 can fire
    calibrate(model, d / "cal", CalibrationConfig(detector="mahalanobis", alpha=0.5, T=10, debounce=1)).write(d / "m")
    return OODAwarePolicy.load(d / "m"), d


def test_ood_report_has_the_contract_keys_and_plots(tiny_policy):
    policy, d = tiny_policy
    report, raw = build_report(policy, seeds=1)
    assert report["alpha"] == 0.5 and report["score"] == "mahalanobis"
    assert set(report["auroc"]) == {*TYPES, "novel_style"}
    assert set(report["auroc_kl"]) == set(report["auroc"])  # the paper's KL beside the shipped score
    assert set(report["auroc_by_score"]) == {"vib_kl", "mahalanobis", "patch"}  # every calibrated score, same frames
    assert report["auroc_by_score"]["mahalanobis"] == pytest.approx(report["auroc"])
    assert report["auroc_by_score"]["vib_kl"] == pytest.approx(report["auroc_kl"])
    assert all(0.0 <= v <= 1.0 for v in report["auroc"].values())
    assert report["auroc"]["sensor_failure"] > 0.9  # even a one-epoch model tells black frames apart
    assert 0.0 <= report["false_alarm_rate"] <= 1.0 and report["n"]["familiar/nominal"] > 10
    paths = write_plots(d / "report", raw, report)
    assert [p.name for p in paths] == ["roc.png", "heatmaps.png"] and all(p.stat().st_size > 1000 for p in paths)


def test_closed_loop_drive_reports_what_happened(tiny_policy):
    policy, _ = tiny_policy
    r = drive_policy(policy, "corridor", seed=0, length_m=3.0, time_factor=3.0)
    assert set(r) >= {"kind", "seed", "reached", "s_m", "t_s", "collision", "mean_abs_lateral_m"}
    assert r["reached"] == (r["s_m"] >= 3.0 and r["collision"] is None) and r["t_s"] <= 9.0 + 1e-6
    assert np.isfinite(r["mean_abs_lateral_m"])
