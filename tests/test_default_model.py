"""The shipped default model loads with the current code and behaves as its report says."""

import json

import numpy as np

from infer_bt.ood.model_folder import ASSETS
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.robot import Observation
from infer_bt.sim.robot import SimRobot

from .conftest import world_spec


def test_shipped_default_loads_and_is_small():
    files = {p.name: p.stat().st_size for p in (ASSETS / "default").iterdir()}
    assert {"policy.pt", "proximity.pt", "band.json", "patch.npz", "RECIPE.json"} <= set(files)
    assert {f"baseline_{n}.pt" for n in ("flow", "rnd", "ae", "vae")} <= set(files)  # the paper's baselines
    every = [q.stat().st_size for q in ASSETS.rglob("*") if q.is_file()]
    assert sum(every) <= 10 * 2**20  # every shipped model together (default and gnm)
    policy = OODAwarePolicy.load("default")
    assert policy.model.cfg.arch == "dec" and policy.band.finite
    assert policy.model.fm_shape[-1] >= 4  # at least 4 feature columns per camera for the bins
    assert policy.detector_name == "proximity" and policy.bins.measure == "level"
    assert policy.detector.proximity.net.grid == policy.model.fm_shape[1:]  # one cell grid for both terms
    from infer_bt.ood.detectors import baselines, shipped
    from infer_bt.ood.model_folder import calibrated_names

    cal = json.loads((ASSETS / "default" / "band.json").read_text())
    assert set(calibrated_names(cal)) == {*shipped(), *baselines()}  # every detector, the baselines included
    from threadpoolctl import threadpool_info

    blas = [(p["filepath"], p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"]
    assert all(n == 1 for _, n in blas), blas  # no second pool


def test_shipped_default_flags_a_blackout_but_not_a_nominal_corridor():
    policy = OODAwarePolicy.load("default")
    robot = SimRobot(world_spec("corridor", 30, peds=0.0), seed=123)
    flags = []
    for _ in range(60):
        p = policy.step(robot.observe())
        flags.append(p.ood)
        robot.command(*p.action)
    assert sum(flags) <= 3 and robot.collision is None and robot.s > 3.0  # drives, mostly in distribution
    black = policy.step(Observation(images=np.zeros((3, 48, 64, 3), np.uint8), pose=np.zeros(3), t=6.0))
    assert black.ood and np.isfinite(black.score) and np.all(np.isfinite(black.heatmap)) and black.side is None


def test_shipped_gnm_is_goal_conditioned_with_the_papers_detector_and_its_goal_check():
    from infer_bt.ood.model_folder import calibrated_names

    files = {p.name for p in (ASSETS / "gnm").iterdir()}
    assert {"policy.pt", "band.json", "ranges.pt", "RECIPE.json"} <= files
    policy = OODAwarePolicy.load("gnm")
    assert policy.model.cfg.arch == "gnm" and policy.goal_conditioned and policy.band.finite
    assert policy.detector_name == "mahalanobis" and policy.alarm.change is not None  # with the change channel
    assert set(calibrated_names(json.loads((ASSETS / "gnm" / "band.json").read_text()))) == {"mahalanobis", "vib_kl"}
    assert policy.goal_bound_m is not None and policy.goal_bound_m > 0
    assert policy.model.fm_shape[1:] == (3, 4)  # the coarser map: 4 columns per camera (dec: 8)
