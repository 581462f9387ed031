"""`ProximityRanges`: a `RangeScan` estimated from the three camera images by a `ProximityNet`.

The net reads the mean inverse depth of every cell of every camera. The nearest thing along a cell column's bearing
is the column's largest estimate: the range is its inverse, no nearer than the net's cap. The floor a forward camera
sees reads about 1.6 m at its nearest (the bottom rows), so a clearance under that is not tripped by the floor.

The net is the model folder's free-space net (``ranges.pt``, `training.ranges`: taught at the off-centre, turned
poses a recovery puts the robot in, capped at 0.25 m) when it has one, else its proximity net (``proximity.pt``,
taught at the path centre only, capped at 0.5 m, and biased near for walls seen obliquely).

This is what the tree's guard reads on a robot without a range sensor of its own (the simulated one): it sees only
what the forward cameras see, so a reversing motion is not guarded by it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..policy.model import to_input
from ..robot import RangeScan
from .proximity import ProximityNet, load_proximity


class ProximityRanges:
    """Range per cell column from the proximity net's estimate.

    Args:
        net: the trained net.
        column_bearings: bearing (rad, left positive) of every pixel column of the cameras side by side
            (`CameraRig.column_angles`).
        cameras: how many cameras those columns are of (three, or one).
    """

    def __init__(self, net: ProximityNet, column_bearings: np.ndarray, source: str = "free-space net",
                 cameras: int = 3):
        self.net = net
        self.source = source
        w = net.grid[1]
        cols = np.asarray(column_bearings, float).reshape(cameras, w, -1)  # [camera, cell column, pixels]
        self.bearings = cols.mean(2).ravel()
        self.cap = float(net.cfg.cap)

    @staticmethod
    def from_folder(folder: str | Path, column_bearings: np.ndarray, cameras: int = 3) -> "ProximityRanges | None":
        """From a model folder's ``ranges.pt``, else its ``proximity.pt``; None when it has neither."""
        for file, source in (("ranges.pt", "free-space net"), ("proximity.pt", "proximity net")):
            path = Path(folder) / file
            if path.is_file():
                return ProximityRanges(load_proximity(path), column_bearings, source, cameras)
        return None

    def scan(self, images: np.ndarray) -> RangeScan:
        """uint8 ``[C, H, W, 3]`` camera images → the scan (one reading per cell column, left camera first)."""
        with torch.no_grad():
            cells = self.net.cells(to_input(images)[None])[0].numpy()  # [3, h, w] inverse depth
        nearest = np.clip(cells.max(1), 1.0 / 50.0, self.cap).ravel()
        return RangeScan(self.bearings, 1.0 / nearest, 1.0 / self.cap, self.source)
