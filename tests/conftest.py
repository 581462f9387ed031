import numpy as np
import pytest

from infer_bt.sim.spec import SegmentSpec, WorldSpec


def world_spec(kind: str = "corridor", length: float = 30.0, peds: float = 0.0, clutter: float = 2.0, style: str = "campus") -> WorldSpec:
    return WorldSpec(style=style, segments=[SegmentSpec(kind=kind, length_m=length, pedestrians_per_100m=peds, clutter_per_10m=clutter)])


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def tiny_trained(tmp_path):
    """A tiny model trained on 2 short demonstrations, a 6-episode calibration set beside it, and ``save(folder)``
    that writes its checkpoint there (for `write_calibration` and `OODAwarePolicy.load`)."""
    from types import SimpleNamespace

    from infer_bt.data.collect import collect
    from infer_bt.policy.config import PolicyConfig, TrainConfig
    from infer_bt.policy.train import save_checkpoint, train
    from infer_bt.sim.render import CameraRig

    rig = CameraRig(width=32, height=24)
    collect(tmp_path / "tr", episodes=2, seed=0, steps=30, rig=rig, length_m=20.0)
    collect(tmp_path / "cal", episodes=6, seed=0, steps=40, rig=rig, length_m=20.0, split="calibration")
    cfg = PolicyConfig(image=(24, 32), latent=8, hidden=16, channels=(8, 8, 8), seq_len=8)
    model, metrics = train(tmp_path / "tr", cfg, TrainConfig(epochs=1, batch=4, threads=1), seed=0)

    def save(folder):
        save_checkpoint(folder / "policy.pt", model, tmp_path / "tr", TrainConfig(), 0, metrics)
        return folder

    return SimpleNamespace(model=model, calib=tmp_path / "cal", save=save)


@pytest.fixture
def run_cli(capsys, monkeypatch):
    """Call ``infer-bt ARGS`` in this process, as its entry point does: returns (exit code, stdout, stderr)."""
    import sys

    from infer_bt import cli

    def call(*args):
        monkeypatch.setattr(sys, "argv", ["infer-bt", *map(str, args)])
        monkeypatch.setattr(cli.console, "file", sys.stderr)
        monkeypatch.setattr(cli.out, "file", sys.stdout)
        capsys.readouterr()
        try:
            cli.main()
            code = 0
        except SystemExit as e:
            code = e.code
        o, e = capsys.readouterr()
        return code, o, e

    return call
