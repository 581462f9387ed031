"""`PatchGaussian`: a per-location Gaussian of the encoder's multi-layer features (PaDiM, Defard et al. 2020).

Why beside the paper's KL: the bottleneck keeps only what changes the action, so a close pedestrian in a side
camera, or clutter the expert would have driven round, barely moves μ (`infer-bt ood-report` compares the
scores). The conv features before the bottleneck still see them. Every conv block's
output (after its activation) is average-pooled to the last block's grid ``h × w`` and concatenated, giving a
``C``-vector per camera and cell; each of the ``3·h·w`` cells has its own mean and (shrunk) covariance, fitted
on nominal frames. The distance map is the Mahalanobis distance per cell; the frame's score is the mean of its
``top_k`` largest cells, so one unusual region is enough to score high. The map itself is the heatmap: it is
already resolved per camera and column, so no gradient is needed to say where the trouble is.

As in PaDiM, the Gaussians may keep a seeded random subset of the ``C`` tapped channels (``channels``): the
precision matrices are most of the step's memory traffic (3·h·w · C² floats, 3.7 MB at C = 80), and PaDiM found
random subsets lose little against all channels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..output_files import write_atomic
from ..policy.model import VIBPolicy
from .bins import bin_weights, upsample_cells
from .detector import POSTERIOR, TAPS, Detector, Evaluation, Forward, register
from .fast_path import packed_mahalanobis, top_k_means


def symmetric(upper: np.ndarray, dim: int) -> np.ndarray:
    """``[L, dim(dim+1)/2]`` upper triangles (row-major, `np.triu_indices`) → the symmetric matrices ``[L, dim, dim]``."""
    iu, ju = np.triu_indices(dim)
    out = np.zeros((len(upper), dim, dim), np.float32)
    out[:, iu, ju] = upper
    out[:, ju, iu] = upper
    return out


@dataclass
class PatchGaussian:
    """Per-cell Gaussians over pooled multi-layer features; ``mean [L, C]``, ``precision [L, C, C]``, L = cams·h·w
    (three cameras, or one)."""

    grid: tuple[int, int]
    mean: np.ndarray
    precision: np.ndarray
    top_k: int = 5
    shrinkage: float = 0.01
    channels: np.ndarray | None = None  # the tapped channels the Gaussians keep (None: all), in increasing order
    _m: np.ndarray = field(init=False, repr=False)
    _mean_t: np.ndarray = field(init=False, repr=False)
    _packed_t: np.ndarray = field(init=False, repr=False)
    _own: np.ndarray = field(init=False, repr=False)  # indices 0..dim-1: taps that hold only the kept channels

    def __post_init__(self) -> None:
        self.grid = tuple(int(g) for g in self.grid)
        self._m = np.ascontiguousarray(self.mean, np.float32)
        p = np.asarray(self.precision, np.float32)
        # The precision matrices are symmetric: their upper triangles (off-diagonals doubled) hold the same
        # quadratic form in 53 % of the memory, and that memory is what the step's distance map costs.
        iu, ju = np.triu_indices(p.shape[-1])
        self._packed_t = np.ascontiguousarray((p[:, iu, ju] * np.where(iu == ju, 1.0, 2.0).astype(np.float32)).T)
        self._mean_t = np.ascontiguousarray(self._m.T)
        if self.channels is not None:
            self.channels = np.asarray(self.channels, np.int64)
            if len(self.channels) != self._m.shape[1]:
                raise ValueError(f"PatchGaussian keeps {len(self.channels)} channels but its mean has {self._m.shape[1]}")
        self._own = np.arange(self.dim, dtype=np.int64)

    @property
    def dim(self) -> int:
        return int(self._m.shape[1])

    @property
    def cameras(self) -> int:
        """How many cameras' cells the Gaussians cover."""
        return len(self._m) // (self.grid[0] * self.grid[1])

    def distance_map(self, taps: torch.Tensor) -> np.ndarray:
        """``taps [N·cams, C, h, w]`` (cameras in order; every tapped channel, or only the kept ``channels``) →
        squared Mahalanobis distance per cell ``[N, cams, h, w]``.

        From here on the maps are numpy: on one frame each torch call on these few cells costs more than its
        arithmetic (the step's score, fusion, heatmap and bins take a fifth of the time in numpy). The distances
        are one compiled pass over the precision matrices' upper triangles (`fast_path.packed_mahalanobis`), about half the
        memory a stacked matmul over the full matrices reads, which also left the rest of the step running from a
        cold cache.
        """
        t = np.ascontiguousarray(taps.numpy() if isinstance(taps, torch.Tensor) else taps, np.float32)
        picked = self.channels if self.channels is not None and t.shape[1] != self.dim else self._own
        n3, _, h, w = t.shape
        cams = self.cameras
        out = np.empty((n3 // cams, cams, h, w), np.float32)
        packed_mahalanobis(t, picked, self._mean_t, self._packed_t, out)
        return out

    def distance_map_reference(self, taps: torch.Tensor | np.ndarray) -> np.ndarray:
        """What `distance_map` computes, in plain numpy (the fast path's reference): per cell c,
        ``(x_c − m_c)ᵀ P_c (x_c − m_c)`` over the kept channels."""
        t = np.asarray(taps.numpy() if isinstance(taps, torch.Tensor) else taps, np.float64)
        if self.channels is not None and t.shape[1] != self.dim:
            t = t[:, self.channels]
        n3, c, h, w = t.shape
        k = self.cameras
        x = t.reshape(n3 // k, k, c, h, w).transpose(0, 1, 3, 4, 2).reshape(n3 // k, k * h * w, c)  # [N, L, C]
        d = x - self._m.astype(np.float64)[None]
        q = np.einsum("nlc,lcd,nld->nl", d, np.asarray(self.precision, np.float64), d)
        return q.reshape(n3 // k, k, h, w).astype(np.float32)

    def score(self, dmap: np.ndarray) -> np.ndarray:
        """Mean of the ``top_k`` largest cells per frame ``[N]``."""
        flat = np.ascontiguousarray(dmap.reshape(len(dmap), -1), np.float32)
        # compiled: in the step, after the distance pass, np.partition + mean ran from a cold cache
        return top_k_means(flat, min(self.top_k, flat.shape[1]))

    def heatmap(self, dmap: np.ndarray, image_hw: tuple[int, int], extra: np.ndarray | None = None) -> np.ndarray:
        """One frame's map ``[cams, h, w]`` → ``[H, cams·W]``: the excess over the distance a nominal cell has on average
        (``C``, the dimension), plus ``extra`` per cell when given (the proximity term), cameras side by side,
        bilinearly upsampled like the Grad-CAM map (OpenCV's linear resize: the same half-pixel sampling)."""
        return upsample_cells(self.cell_map(dmap, extra), image_hw, len(dmap))

    def cell_map(self, dmap: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray:
        """The heatmap before upsampling: ``[h, cams·w]``, cameras side by side."""
        cams, h, w = dmap.shape
        out = np.empty((h, cams, w), np.float32)  # written in the side-by-side order: no copy after
        np.subtract(dmap.transpose(1, 0, 2), np.float32(self.dim), out=out)
        np.maximum(out, 0.0, out=out)
        if extra is not None:
            out += extra.transpose(1, 0, 2)
        return out.reshape(h, cams * w)

    # -- fitting -------------------------------------------------------------------------------------------

    class Accumulator:
        """Running sums of the per-cell features, so fitting never holds all calibration frames in memory."""

        def __init__(self, cameras: int = 3) -> None:
            self.cameras = cameras
            self.n = 0
            self.s: torch.Tensor | None = None
            self.ss: torch.Tensor | None = None

        def add(self, taps: torch.Tensor) -> None:
            n3, c, h, w = taps.shape
            k = self.cameras
            x = taps.view(n3 // k, k, c, h, w).permute(1, 3, 4, 0, 2).reshape(k * h * w, n3 // k, c).double()
            if self.s is None:
                self.s, self.ss = x.sum(1), torch.einsum("lnc,lnd->lcd", x, x)
            else:
                self.s += x.sum(1)
                self.ss += torch.einsum("lnc,lnd->lcd", x, x)
            self.n += n3 // k

    @staticmethod
    def fit(acc: "PatchGaussian.Accumulator", grid: tuple[int, int], top_k: int = 5,
            shrinkage: float = 0.01, dims: int | None = None, seed: int = 0) -> "PatchGaussian":
        """Mean and shrunk covariance per cell: ``(1−λ)Σ + λ·tr(Σ)/C·I`` keeps every precision well conditioned.

        ``dims`` below the tapped channel count keeps that many channels, drawn at random with ``seed`` (PaDiM's
        random dimensionality reduction); the Gaussians are then those channels' marginals."""
        if acc.n < 2:
            raise ValueError("PatchGaussian.fit needs at least two frames")
        mean = acc.s / acc.n
        cov = acc.ss / acc.n - torch.einsum("lc,ld->lcd", mean, mean)
        channels = None
        if dims is not None and dims < cov.shape[-1]:
            if dims < 1:
                raise ValueError("PatchGaussian.fit: dims must be at least 1")
            channels = np.sort(np.random.default_rng(seed).choice(cov.shape[-1], dims, replace=False))
            idx = torch.from_numpy(channels)
            mean, cov = mean[:, idx], cov[:, idx][:, :, idx]
        c = cov.shape[-1]
        scale = torch.diagonal(cov, dim1=1, dim2=2).sum(-1) / c
        cov = (1 - shrinkage) * cov + shrinkage * scale[:, None, None] * torch.eye(c, dtype=cov.dtype)
        return PatchGaussian(grid, mean.float().numpy(), torch.linalg.inv(cov).float().numpy(), top_k, shrinkage, channels)

    # -- storage (the arrays are megabytes: an .npz beside band.json, not JSON) ------------------------------

    def to_dict(self, file: str = "patch.npz") -> dict:
        return {"kind": "patch", "file": file, "grid": list(self.grid), "top_k": self.top_k, "shrinkage": self.shrinkage}

    def save(self, path: str | Path) -> None:
        import io

        buf = io.BytesIO()
        extra = {} if self.channels is None else {"channels": self.channels}
        # the upper triangles only: all the step reads (see __post_init__), in 53 % of the bytes
        iu, ju = np.triu_indices(self.dim)
        upper = np.asarray(self.precision, np.float32)[:, iu, ju]
        np.savez(buf, mean=self.mean.astype(np.float32), precision_upper=upper, **extra)
        write_atomic(Path(path), buf.getvalue())

    @staticmethod
    def load(d: dict, folder: str | Path) -> "PatchGaussian":
        with np.load(Path(folder) / d["file"]) as z:
            precision = z["precision"] if "precision" in z.files else symmetric(z["precision_upper"], z["mean"].shape[1])
            return PatchGaussian(tuple(d["grid"]), z["mean"], precision, int(d["top_k"]), float(d["shrinkage"]),
                                 z["channels"] if "channels" in z.files else None)


@register
class PatchDetector(Detector):
    """The patch Gaussians as a detector: the score is the mean of the ``top_k`` largest cell distances, the heatmap
    the cells' excess over a nominal cell's expected distance (no gradient), its bins scored by level."""

    kind = "patch"
    help = "per-cell Gaussians of the encoder's tapped features (PaDiM-like), the heatmap their excess distance"
    needs = frozenset({POSTERIOR, TAPS})
    bins_measure = "level"
    rank = 2
    goal_policies = True
    fit_reads_taps = True

    @classmethod
    def from_calibration(cls, calib) -> "PatchDetector":
        cfg = calib.config
        return cls(PatchGaussian.fit(calib.taps, calib.model.fm_shape[1:], top_k=cfg.patch_top_k, dims=cfg.patch_dims,
                                     seed=cfg.seed))

    def __init__(self, gaussian: PatchGaussian):
        self.gaussian = gaussian
        self.grid = gaussian.grid
        self._weights: tuple | None = None  # (image size, its `bin_weights`)

    def bin_weights(self, image_hw: tuple[int, int]) -> np.ndarray:
        """Each cell's share of each bin's mean in the upsampled heatmap (built once per image size)."""
        if self._weights is None or self._weights[0] != tuple(image_hw):
            cams = self.gaussian.cameras
            self._weights = (tuple(image_hw), bin_weights((self.grid[0], cams * self.grid[1]), image_hw, cams))
        return self._weights[1]

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        dmap = self.gaussian.distance_map(fwd.taps)  # [1, cams, h, w]
        score = float(self.gaussian.score(dmap)[0])
        cells = self.gaussian.cell_map(dmap[0])
        masses = self.bin_weights(model.cfg.image) @ cells.ravel()  # = bin_masses(heatmap), from the cells
        return Evaluation(score, upsample_cells(cells, model.cfg.image, len(dmap[0])), masses, score)

    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        return self.gaussian.score(self.gaussian.distance_map(fwd.taps))

    def to_dict(self, folder: Path | None = None) -> dict:
        d = self.gaussian.to_dict()
        if folder is not None:
            self.gaussian.save(Path(folder) / d["file"])
        return d

    @classmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "PatchDetector":
        if folder is None:
            raise ValueError("loading a patch detector needs the folder holding its arrays")
        return cls(PatchGaussian.load(d, folder))
