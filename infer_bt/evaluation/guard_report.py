"""How well a model folder's camera-based free-space estimate serves the tree's guard, frame by frame.

Held-out frames at the poses a recovery puts the robot in (`training.ranges.free_space_frames` with a seed the net
was not trained on), with the renderer's depth as the truth: how often the guard would stop a straight drive with
the way clear well beyond the clearance (a false block), and how often it would miss something nearer than the
clearance in its way (a miss, in that one frame — driving on, the next frames get another look).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..ood.proximity import load_proximity
from ..ood.proximity_ranges import ProximityRanges
from ..recovery.guard import nearest_in_path
from ..robot import RangeScan
from ..training.ranges import RANGE_CAP, free_space_frames
from ..tree_parameters import PARAMETERS


def guard_report(folder: Path, column_bearings: np.ndarray, episodes: int = 30, seed: int = 7,
                 clearance_m: float = PARAMETERS["guard_clearance_m"].default, slack_m: float = 0.3, on_progress=None) -> dict:
    """Per net in the folder (``ranges.pt``, ``proximity.pt``): the false-block and miss rates at ``clearance_m``
    (a false block: the estimate blocks with the true way clear beyond ``clearance_m + slack_m``)."""
    images, labels = free_space_frames(episodes, seed, on_progress=on_progress)
    true_ranges = 1.0 / np.clip(labels.astype(float).max(2).reshape(len(labels), -1), 1.0 / 50.0, RANGE_CAP)
    nets = {f: ProximityRanges(load_proximity(folder / f), column_bearings) for f in ("ranges.pt", "proximity.pt")
            if (folder / f).is_file()}
    if not nets:
        raise ValueError(f"{folder} has neither ranges.pt nor proximity.pt")
    bearings = next(iter(nets.values())).bearings
    truth = np.array([nearest_in_path(RangeScan(bearings, r, 1.0 / RANGE_CAP), clearance_m=clearance_m)[0]
                      for r in true_ranges])
    clear, near = truth >= clearance_m + slack_m, truth < clearance_m
    out: dict = {"frames": len(images), "episodes": episodes, "seed": seed, "clearance_m": clearance_m,
                 "clear_frames": int(clear.sum()), "near_frames": int(near.sum()), "nets": {}}
    for name, net in nets.items():
        est = np.array([nearest_in_path(net.scan(im), clearance_m=clearance_m)[0] for im in images])
        out["nets"][name] = {"false_block_rate": float(np.mean(est[clear] < clearance_m)) if clear.any() else None,
                             "miss_rate": float(np.mean(est[near] >= clearance_m)) if near.any() else None}
    return out
