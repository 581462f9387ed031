"""Proximity: a small CNN that reads how near things are in each camera cell, and the score it adds to the detector.

Why beside the patch score: a pedestrian 0.5-1.5 m from a side camera shows only its legs, and in the park two
trouser colours are close to the trunk colour — the encoder's features put the legs where trunks 2 m away sit.
What does differ is distance: nominal driving never has anything that close in the inner columns of a side camera.
The policy's encoder, taught depth beside the action (`PolicyConfig.depth_weight`), did not learn it, because
nominal demonstrations hold nothing that close. This net is trained for depth alone, on frames from
training worlds with random static objects (cylinders and boxes in the style's non-pedestrian colours, or random
ones) dropped 0.35-3 m around the robot, with colour jitter so it reads geometry rather than the palette. No
pedestrian and no failure is ever in its training data.

Its per-cell estimate is scored against where nominal calibration frames put it (a per-cell z-score); the frame's
proximity is its largest z. The detector's score is the patch score plus ``weight · max(0, z_max − offset)``
(``offset`` the nominal mean of z_max, ``weight`` the ratio of the two scores' nominal spreads), so it stays in
the patch score's units — the band, the onset channel and the bins work on it unchanged — and the heatmap gains the
same excess per cell.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..policy.model import VIBPolicy, conv_blocks, to_input
from .bins import upsample_cells
from .detector import IMAGES, POSTERIOR, TAPS, Evaluation, Forward, posterior_of_each, register
from .fast_path import SharedPass, proximity_tail
from .patch import PatchDetector, PatchGaussian

CELL = 8  # pixels per cell side: the patch grid of the default encoder (48 x 64 -> 6 x 8)


@dataclass
class ProximityConfig:
    """The proximity net: per-camera CNN (stride-2 blocks) → inverse depth per cell, capped at ``cap`` m⁻¹.

    Attributes:
        downsample: the camera image is average-pooled by this factor before the first block (1: full resolution).
        head: ``conv3`` (shipped: a 3×3 conv over the blocks' output and the column summary) or ``pointwise``
            (1×1 convs there): cheaper and better frame by frame, worse in closed loop (docs/results.md), so an
            option, not the default.
    """

    channels: tuple[int, ...] = (16, 32, 32)
    image: tuple[int, int] = (48, 64)
    cap: float = 2.0
    downsample: int = 1
    head: str = "conv3"

    def __post_init__(self) -> None:
        if self.head not in ("conv3", "pointwise"):
            raise ValueError(f"ProximityConfig.head must be conv3 or pointwise, not {self.head!r}")
        if self.downsample < 1:
            raise ValueError("ProximityConfig.downsample must be at least 1")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @staticmethod
    def from_dict(d: dict) -> "ProximityConfig":
        # checkpoints from before downsample/head existed were full-resolution conv3 nets
        return ProximityConfig(tuple(d["channels"]), tuple(d["image"]), float(d["cap"]), int(d.get("downsample", 1)),
                               d.get("head", "conv3"))


class ProximityNet(nn.Module):
    """``[N, 3, H, W]`` camera images in [0, 1] → mean inverse depth per cell ``[N, h, w]``.

    After the conv blocks, every column also sees a summary of its whole height (a full-height conv), since what
    says "near" for a column is often at its ends: a base below the image, a top above it.
    """

    def __init__(self, cfg: ProximityConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = conv_blocks(cfg.channels)
        c_in = cfg.channels[-1]
        self.column = nn.Conv2d(c_in, c_in, (self.grid[0], 1))
        k = 3 if cfg.head == "conv3" else 1
        self.head = nn.Sequential(nn.Conv2d(2 * c_in, c_in, k, padding=k // 2), nn.ELU(), nn.Conv2d(c_in, 1, 1))

    @property
    def grid(self) -> tuple[int, int]:
        n = self.cfg.downsample * 2 ** len(self.cfg.channels)
        return self.cfg.image[0] // n, self.cfg.image[1] // n

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.cfg.downsample > 1:
            x = F.avg_pool2d(x, self.cfg.downsample)
        return self.from_features(self.encoder(x))

    def from_features(self, a: torch.Tensor) -> torch.Tensor:
        """The estimate from the conv blocks' output ``a [N, C, h, w]``."""
        col = F.elu(self.column(a)).expand(-1, -1, a.shape[2], -1)
        return self.head(torch.cat([a, col], 1))[:, 0]

    def cells(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, 3 cams, 3, H, W]`` → ``[N, 3, h, w]``."""
        return self(x.flatten(0, 1)).view(x.shape[0], x.shape[1], *self.grid)


def load_proximity(path: str | Path) -> ProximityNet:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    net = ProximityNet(ProximityConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["state_dict"])
    for p in net.parameters():
        p.requires_grad_(False)
    return net.eval()


# -- the score -------------------------------------------------------------------------------------------------


@dataclass
class ProximityScore:
    """The fitted proximity term: per-cell nominal mean / std of the net's estimate, and how it joins the patch score.

    Attributes:
        net: the trained `ProximityNet`.
        mean, std: ``[3, h, w]`` of the estimate on nominal calibration frames.
        offset: nominal mean of a frame's largest z.
        weight: patch-score units per unit of z (nominal std of the patch score over that of z_max).
    """

    net: ProximityNet
    mean: np.ndarray
    std: np.ndarray
    offset: float = 0.0
    weight: float = 1.0
    file: str = "proximity.pt"
    _m: np.ndarray = field(init=False, repr=False)
    _s: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._m = np.asarray(self.mean, np.float32)
        self._s = np.maximum(np.asarray(self.std, np.float32), np.float32(1e-3))

    def zmap(self, x: torch.Tensor) -> np.ndarray:
        """``[N, 3 cams, 3, H, W]`` images in [0, 1] → per-cell z ``[N, 3, h, w]``."""
        with torch.no_grad():
            return self.standardise(self.net.cells(x).numpy())

    def standardise(self, estimates: np.ndarray) -> np.ndarray:
        """The net's estimates ``[N, 3, h, w]`` → per-cell z against the nominal calibration frames."""
        return (estimates - self._m) / self._s

    def excess(self, z: np.ndarray) -> np.ndarray:
        """What each cell adds to the score's heatmap (patch-score units): ``weight · max(0, z − offset)``."""
        return self.weight * np.maximum(z - self.offset, 0.0)

    def frame(self, dmap: np.ndarray, estimate: np.ndarray, top_k: int, dim: int,
              bin_w: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """The step's whole tail for one frame: the patch distance map ``dmap [3, h, w]`` (``dim`` channels, the
        patch score the mean of its ``top_k`` largest cells) and the net's ``estimate [3, h, w]`` → (fused score,
        patch score, the heatmap's cells ``[h, 3w]``, their bin masses ``bin_w @ cells``).

        The batch path's numpy calls, compiled into one (`fast_path.proximity_tail`): each of those calls started
        from a cold cache in the step.
        """
        cams, h, w = dmap.shape
        cells = np.empty((h, cams * w), np.float32)
        masses = np.empty(len(bin_w))
        fused, patch = proximity_tail(np.ascontiguousarray(dmap, np.float32), np.ascontiguousarray(estimate, np.float32),
                                   self._m, self._s, np.float32(self.offset), np.float32(self.weight), int(top_k),
                                   np.float32(dim), bin_w, cells, masses)
        return float(fused), float(patch), cells, masses

    def fuse(self, patch_score: np.ndarray, excess: np.ndarray) -> np.ndarray:
        """The detector's score ``[N]``: the patch score plus the excess (`excess`) of the frame's nearest cell,
        which is ``weight · max(0, z_max − offset)`` since the excess is monotone in z."""
        return patch_score + excess.reshape(len(excess), -1).max(1)

    @staticmethod
    def fit(net: ProximityNet, estimates: np.ndarray, patch_scores: np.ndarray) -> "ProximityScore":
        """From the net's estimates ``[N, 3, h, w]`` on nominal fit frames and their patch scores ``[N]``."""
        mean, std = estimates.mean(0), np.maximum(estimates.std(0), 1e-3)
        zmax = ((estimates - mean) / std).reshape(len(estimates), -1).max(1)
        return ProximityScore(net, mean, std, float(zmax.mean()), float(np.std(patch_scores) / max(np.std(zmax), 1e-6)))

    def to_dict(self) -> dict:
        return {"file": self.file, "mean": np.asarray(self.mean).tolist(), "std": np.asarray(self.std).tolist(),
                "offset": self.offset, "weight": self.weight}

    @staticmethod
    def from_dict(d: dict, folder: str | Path) -> "ProximityScore":
        return ProximityScore(load_proximity(Path(folder) / d["file"]), np.array(d["mean"], np.float32),
                              np.array(d["std"], np.float32), float(d["offset"]), float(d["weight"]), d["file"])


@register
class ProximityDetector(PatchDetector):
    """The shipped detector: the patch score plus how much nearer than usual the proximity net sees something in
    any cell (`ProximityScore`); the heatmap is the patch cells' excess plus the proximity excess per cell.

    Its step runs the fast path when the policy encoder and the proximity net have the same block shapes: both
    nets' conv blocks in one grouped stack (`fast_path.SharedPass`), the head as numpy matmuls, and the score,
    cells and bin masses in one compiled call (`fast_path.proximity_tail`). The plain path below gives the same
    numbers (tests/test_detector_reference.py) and is what runs otherwise.
    """

    kind = "proximity"
    help = "this project's (shipped default): the patch score fused with the proximity net's nearness per cell"
    needs = frozenset({POSTERIOR, TAPS, IMAGES})
    rank = 0
    goal_policies = False  # its net's cells are the default encoder's grid
    onset_sources = ("score", "patch")

    @classmethod
    def from_calibration(cls, calib) -> "ProximityDetector | None":
        """On the patch detector (fitted first) and the proximity net's estimates; None without a net."""
        if calib.proximity is None:
            return None
        patch = calib.fitted("patch")
        estimates = []
        for i, ep in enumerate(calib.episodes):
            with torch.no_grad():
                estimates.append(np.concatenate([calib.proximity.cells(to_input(ep.images[j : j + 256])).numpy()
                                                 for j in range(0, len(ep.images), 256)]))
            calib.progress("proximity", i + 1, len(calib.episodes))
        prox = ProximityScore.fit(calib.proximity, calib.fit_part(estimates), calib.fit_part(calib.scores["patch"]))
        det = cls(patch.gaussian, prox)
        det._estimates = estimates  # for `calibration_scores`, then dropped
        return det

    def calibration_scores(self, calib) -> list[np.ndarray]:
        prox, estimates = self.proximity, self.__dict__.pop("_estimates")
        return [prox.fuse(ps, prox.excess(prox.standardise(est))) for ps, est in zip(calib.scores["patch"], estimates)]

    def __init__(self, gaussian: PatchGaussian, proximity: ProximityScore):
        super().__init__(gaussian)
        self.proximity = proximity
        self._shared: tuple | None = None  # (the encoder it was built for, its SharedPass or None)

    def shared_pass(self, model: VIBPolicy) -> SharedPass | None:
        """The encoder and the proximity net fused into one conv stack (built once per policy), or None when their
        blocks differ."""
        net = getattr(model.encoder, "net", None)  # a wrapped module (`ModulePolicy`) has no conv stack to share
        if self._shared is None or self._shared[0] is not net:
            self._shared = (net, SharedPass(net, self.proximity.net)
                            if net is not None and SharedPass.compatible(net, self.proximity.net) else None)
        return self._shared[1]

    def encode(self, model: VIBPolicy, x: torch.Tensor) -> Forward:
        shared = self.shared_pass(model)
        if shared is None:
            return super().encode(model, x)
        with torch.no_grad():  # the proximity net's blocks run in the same conv calls as the encoder's
            fm, taps, prox_features = shared.pooled(x.flatten(0, 1), self.grid)
            fm = fm.view(x.shape[0], x.shape[1], *fm.shape[1:])
            mu, logvar = posterior_of_each(model, fm)
        return Forward(x, fm, mu, logvar, taps, {"proximity_features": prox_features})

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        g, weights = self.gaussian, self.bin_weights(model.cfg.image)
        dmap = g.distance_map(fwd.taps)  # [1, 3, h, w]
        if "proximity_features" in fwd.extra:  # fast path: the head in numpy, the tail in one compiled call
            estimate = self._shared[1].estimate(fwd.extra["proximity_features"])
            score, patch_score, cells, masses = self.proximity.frame(dmap[0], estimate, g.top_k, g.dim, weights)
        else:  # plain path
            patch = g.score(dmap)
            excess = self.proximity.excess(self.proximity.zmap(fwd.x))  # [1, 3, h, w]
            score, patch_score = float(self.proximity.fuse(patch, excess)[0]), float(patch[0])
            cells = g.cell_map(dmap[0], excess[0])
            masses = weights @ cells.ravel()
        return Evaluation(score, upsample_cells(cells, model.cfg.image, model.cfg.cameras), masses, patch_score)

    def evaluate_many(self, fwd: Forward, model: VIBPolicy, n: int) -> list[Evaluation]:
        """On the fast path, every run's distance map and proximity head in one call each, then each frame's tail
        (`ProximityScore.frame`) as `evaluate` runs it."""
        if "proximity_features" not in fwd.extra:
            return super().evaluate_many(fwd, model, n)
        g, weights = self.gaussian, self.bin_weights(model.cfg.image)
        dmaps = g.distance_map(fwd.taps)  # [n, 3, h, w]
        estimates = self._shared[1].estimate(fwd.extra["proximity_features"])  # [n·3, h, w]
        cams = estimates.shape[0] // n
        out = []
        for i in range(n):
            score, patch_score, cells, masses = self.proximity.frame(dmaps[i], estimates[i * cams : (i + 1) * cams],
                                                                     g.top_k, g.dim, weights)
            out.append(Evaluation(score, upsample_cells(cells, model.cfg.image, model.cfg.cameras), masses, patch_score))
        return out

    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        patch = self.gaussian.score(self.gaussian.distance_map(fwd.taps))
        return self.proximity.fuse(patch, self.proximity.excess(self.proximity.zmap(fwd.x)))

    def patch_scores(self, model: VIBPolicy, images: np.ndarray, batch: int = 256) -> np.ndarray:
        """The appearance part alone (what an onset channel with ``source: patch`` reads), per frame."""
        return PatchDetector(self.gaussian).scores(model, images, batch)

    def to_dict(self, folder: Path | None = None) -> dict:
        return {**super().to_dict(folder), "kind": "proximity", "proximity": self.proximity.to_dict()}

    @classmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "ProximityDetector":
        if folder is None:
            raise ValueError("loading a proximity detector needs the folder holding its arrays")
        return cls(PatchGaussian.load(d, folder), ProximityScore.from_dict(d["proximity"], folder))
