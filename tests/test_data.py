"""Dataset round trip, determinism, and interrupted-collect safety."""

import json

import numpy as np
import pytest

from infer_bt.data.collect import collect
from infer_bt.data.episodes import iter_episodes, load_episode, manifest_digest, read_manifest
from infer_bt.sim.render import CameraRig

TINY = dict(steps=12, rig=CameraRig(width=32, height=24), length_m=20.0)


def test_collect_round_trip(tmp_path):
    manifest = collect(tmp_path / "d", episodes=3, seed=5, **TINY)
    assert manifest["counts"] == {"episodes": 3, "frames": 36}
    assert read_manifest(tmp_path / "d") == json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert {e["kind"] for e in manifest["episodes"]} == {"corridor", "plaza", "park"}
    eps = list(iter_episodes(tmp_path / "d"))
    ep = eps[0]
    assert ep.images.shape == (12, 3, 24, 32, 3) and ep.images.dtype == np.uint8
    assert ep.expert.shape == (12, 2) and ep.executed.dtype == np.float32
    assert ep.meta["frames"] == 12 and ep.meta["style"] in ("campus", "campus_dusk")
    # DART: executed differs from the clean label, but stays close to it
    assert not np.allclose(ep.executed, ep.expert) and np.abs(ep.executed - ep.expert).max() < 1.0
    assert np.all(np.diff(ep.s) > -0.2)  # the robot makes progress along the route


def test_collect_is_deterministic(tmp_path):
    a = collect(tmp_path / "a", episodes=2, seed=9, **TINY)
    b = collect(tmp_path / "b", episodes=2, seed=9, **TINY)
    c = collect(tmp_path / "c", episodes=2, seed=10, **TINY)
    assert manifest_digest(a) == manifest_digest(b) != manifest_digest(c)


def test_interrupted_collect_keeps_finished_episodes_and_resumes(tmp_path):
    def interrupt(i, ep):
        if i == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(tmp_path / "d", episodes=4, seed=3, on_episode=interrupt, **TINY)
    m = read_manifest(tmp_path / "d")
    assert m["counts"]["episodes"] == 2  # episode 1 was written and listed before the interrupt
    files = sorted(p.name for p in (tmp_path / "d" / "episodes").iterdir())
    assert files == ["ep_000000.npz", "ep_000001.npz"]  # no partial or temporary file left behind
    assert not list((tmp_path / "d").glob(".*tmp"))
    for e in m["episodes"]:
        load_episode(tmp_path / "d" / e["file"])  # each listed file is whole
    resumed = collect(tmp_path / "d", episodes=4, seed=3, **TINY)
    fresh = collect(tmp_path / "f", episodes=4, seed=3, **TINY)
    assert manifest_digest(resumed) == manifest_digest(fresh)


def test_collect_refuses_a_different_collection_in_the_same_folder(tmp_path):
    collect(tmp_path / "d", episodes=1, seed=1, **TINY)
    with pytest.raises(ValueError, match="different collection"):
        collect(tmp_path / "d", episodes=1, seed=2, **TINY)


def test_policy_rollouts_are_collected_in_the_same_format(tmp_path):
    from infer_bt.data.collect import collect
    from infer_bt.data.episodes import iter_episodes
    from infer_bt.ood.policy import OODAwarePolicy

    policy = OODAwarePolicy.load("default")
    m = collect(tmp_path / "roll", 2, seed=0, split="calibration", steps=30, rig=policy.model.cfg.rig(),
                policy=policy, driver="policy:default")
    assert m["config"]["driver"] == "policy:default" and len(m["episodes"]) == 2
    eps = list(iter_episodes(tmp_path / "roll"))
    assert all(len(e) == 30 for e in eps)
    # the policy drove: what was executed is not the expert's (noise-free) label, but close to it on a nominal path
    diff = np.abs(eps[0].executed - eps[0].expert).mean(0)
    assert diff.max() > 1e-4 and diff[1] < 0.3
    again = collect(tmp_path / "roll", 2, seed=0, split="calibration", steps=30, rig=policy.model.cfg.rig(),
                    policy=policy, driver="policy:default")
    assert again == m  # resumable like demonstrations
