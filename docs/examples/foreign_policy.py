"""A policy this project does not ship, trained on imported data, behind its detectors and its tree.

The data is a robot's recording: here one-camera drives in the simulator, written as a ROS 2 bag (MCAP) and
imported back, as a team would import its own robot's bags. `SmallDriver` is a plain CNN that maps one camera
image to (v, ω); nothing in it knows about detectors. `ModulePolicy` taps three of its layers, the patch Gaussians
are calibrated on those taps, and the wrapped policy runs the paper's NF2 local-minimum scenario through the tree.

    python docs/examples/foreign_policy.py WORK_DIR          # about 20 s on one core

tests/test_own_data.py runs it with fewer episodes and epochs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from infer_bt.data.bag_export import write_bag
from infer_bt.data.bag_import import import_bag
from infer_bt.data.collect import collect
from infer_bt.data.episodes import iter_episodes
from infer_bt.mission.runner import MissionRunner
from infer_bt.mission.schema import load_mission
from infer_bt.ood.policy import OODAwarePolicy
from infer_bt.policy.module_adapter import ModulePolicy
from infer_bt.shipped import missions
from infer_bt.sim.render import CameraRig
from infer_bt.training.calibrate import calibrate
from infer_bt.training.calibration_config import CalibrationConfig

RIG = CameraRig(cameras=1, fov_deg=90.0)  # one forward camera, 64×48, like the paper's authors' robot


class SmallDriver(nn.Module):
    """One camera image ``[N, 3, 48, 64]`` in [0, 1] → (v m/s, ω rad/s)."""

    def __init__(self):
        super().__init__()
        self.trunk = nn.Sequential(nn.Conv2d(3, 16, 5, 2, 2), nn.ReLU(), nn.Conv2d(16, 32, 3, 2, 1), nn.ReLU(),
                                   nn.Conv2d(32, 32, 3, 2, 1), nn.ReLU())
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(32 * 6 * 8, 64), nn.ReLU(), nn.Linear(64, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x))


def imported(work: Path, name: str, episodes: int, steps: int, split: str) -> Path:
    """Simulated drives → a bag → imported episodes (what `infer-bt import-bag` does with a robot's bag)."""
    sim = work / f"{name}_sim"
    collect(sim, episodes=episodes, seed=7, steps=steps, rig=RIG, split=split, length_m=20.0)
    bag = work / f"{name}_bag"
    topics = write_bag(iter_episodes(sim), bag, "mcap")
    out = work / name
    import_bag(bag, out, topics, RIG, split=split)
    return out


def train(net: SmallDriver, data: Path, epochs: int, seed: int = 0) -> None:
    """Behaviour cloning on the recorded actions, the plain way."""
    torch.manual_seed(seed)
    eps = list(iter_episodes(data))
    x = torch.from_numpy(np.concatenate([e.images[:, 0] for e in eps])).permute(0, 3, 1, 2).float() / 255
    y = torch.from_numpy(np.concatenate([e.executed for e in eps]))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for _ in range(epochs):
        for idx in torch.randperm(len(x)).split(32):
            loss = (net(x[idx]) - y[idx]).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    net.eval()


def main(work: Path, episodes: int = 12, steps: int = 100, epochs: int = 8, seed: int = 0):
    torch.set_num_threads(1)
    work.mkdir(parents=True, exist_ok=True)
    net = SmallDriver()
    train(net, imported(work, "train", episodes, steps, "train"), epochs)
    wrapped = ModulePolicy(net, taps=["trunk.1", "trunk.3", "trunk.5"], rig=RIG)  # the ReLUs after each conv
    cal = imported(work, "calibration", 2 * episodes, 40, "calibration")
    config = CalibrationConfig(detector="patch", T=20, alpha=0.2, onset_alpha=0.0, change_alpha=0.0)
    calibrate(wrapped, cal, config).write(work)  # band.json and patch.npz
    policy = OODAwarePolicy.from_module(wrapped, calibration=work)
    run = MissionRunner(load_mission(missions()["nf2_local_minimum"]), policy=policy, seed=seed).run()
    actions = [e["detail"] for e in run.events if e["kind"] == "recovery_action"]
    print(f"nf2_local_minimum: {run.outcome}; {run.distance_m:.1f} m; recovery actions: {', '.join(actions) or 'none'}")
    return run


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "foreign_policy_run"))
