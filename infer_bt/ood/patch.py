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

import cv2
import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..compile_cache import cache_for
from ..specfile import write_atomic
from .bins import bin_masses

CACHE = cache_for(__file__)  # numba cannot cache everywhere: see compile_cache


def upsample_cells(cells: np.ndarray, image_hw: tuple[int, int]) -> np.ndarray:
    """A cell map ``[h, 3w]`` → ``[H, 3W]`` by OpenCV's linear resize (torch's bilinear half-pixel sampling)."""
    return cv2.resize(cells, (3 * image_hw[1], image_hw[0]), interpolation=cv2.INTER_LINEAR)


def bin_weights(cells_hw: tuple[int, int], image_hw: tuple[int, int]) -> np.ndarray:
    """``[3, h·3w]``: each cell's share of each bin's mean in the upsampled map (`upsample_cells` is linear), so
    ``bin_weights @ cells.ravel()`` is `bin_masses` of the upsampled map without upsampling it."""
    n = cells_hw[0] * cells_hw[1]
    impulses = np.eye(n, dtype=np.float32).reshape(n, *cells_hw)
    return np.stack([bin_masses(upsample_cells(m, image_hw)) for m in impulses], 1)


def tapped_features(net: nn.Sequential, x: torch.Tensor, grid: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """One pass of the per-camera CNN ``net`` over ``x [N, 3, H, W]``.

    Returns:
        (the last block's feature map ``[N, C_last, h, w]``, every block's output pooled to ``grid`` and
        concatenated ``[N, ΣC, h, w]``). A block ends at each activation after a conv.
    """
    blocks = []
    for layer in net:
        x = layer(x)
        if not isinstance(layer, nn.Conv2d):
            blocks.append(x)
    return x, pooled_taps(blocks, grid)


def pooled_taps(blocks: list[torch.Tensor], grid: tuple[int, int]) -> torch.Tensor:
    """Every block's output average-pooled to ``grid`` and concatenated ``[N, ΣC, h, w]``."""
    return torch.cat([pool_to(b, grid) for b in blocks], 1)


def pool_to(b: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    h, w = b.shape[-2:]
    if (h, w) == tuple(grid):
        return b
    if h % grid[0] == 0 and w % grid[1] == 0:  # whole cells: the same means as adaptive pooling, a quarter faster
        return F.avg_pool2d(b, (h // grid[0], w // grid[1]))
    return F.adaptive_avg_pool2d(b, grid)


# Compiled when this module is imported (an explicit signature; cached beside it), not at the first step: numba's
# first compile loads SciPy's BLAS, and `one_blas_thread` must see that library to hold it to one thread.
@numba.njit("void(float32[:, :, :, ::1], int64[::1], float32[:, ::1], float32[:, ::1], float32[:, :, :, ::1])",
            cache=CACHE, nogil=True, fastmath={"reassoc", "contract", "nsz", "arcp"})  # no nnan/ninf: NaN propagates
def _packed_mahalanobis(taps, channels, mean_t, packed_t, out):  # pragma: no cover - compiled
    """Squared Mahalanobis distance per cell, reading each symmetric precision matrix's upper triangle only.

    ``taps [N·3, C_all, h, w]``, ``channels [C]`` (which of ``C_all`` the Gaussians keep), ``mean_t [C, L]``,
    ``packed_t [C(C+1)/2, L]`` (row-major upper triangles, off-diagonal entries doubled) → ``out [N, 3, h, w]``.
    Cells are the innermost axis, so every loop is a contiguous run of L = 3·h·w lanes.
    """
    n3, _, h, w = taps.shape
    c, cells = mean_t.shape
    hw = h * w
    y = np.empty((c, cells), np.float32)
    acc = np.empty(cells, np.float32)
    row = np.empty(cells, np.float32)
    for f in range(n3 // 3):
        for i in range(c):
            for cam in range(3):
                src = taps[f * 3 + cam, channels[i]]
                for r in range(h):
                    for col in range(w):
                        y[i, cam * hw + r * w + col] = src[r, col] - mean_t[i, cam * hw + r * w + col]
        acc[:] = 0.0
        k = 0
        for i in range(c):
            row[:] = 0.0
            for j in range(i, c):
                pk, yj = packed_t[k], y[j]
                for m in range(cells):
                    row[m] += pk[m] * yj[m]
                k += 1
            yi = y[i]
            for m in range(cells):
                acc[m] += yi[m] * row[m]
        for cam in range(3):
            for r in range(h):
                for col in range(w):
                    out[f, cam, r, col] = acc[cam * hw + r * w + col]


@numba.njit("float32[::1](float32[:, ::1], int64)", cache=CACHE, nogil=True)
def _top_k_means(rows, k):  # pragma: no cover - compiled
    """Mean of the ``k`` largest values of each row."""
    out = np.empty(rows.shape[0], np.float32)
    for i in range(rows.shape[0]):
        ordered = np.sort(rows[i])
        total = np.float32(0.0)
        for j in range(rows.shape[1] - k, rows.shape[1]):
            total += ordered[j]
        out[i] = total / np.float32(k)
    return out


@dataclass
class PatchGaussian:
    """Per-cell Gaussians over pooled multi-layer features; ``mean [L, C]``, ``precision [L, C, C]``, L = 3·h·w."""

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

    def distance_map(self, taps: torch.Tensor) -> np.ndarray:
        """``taps [N·3, C, h, w]`` (cameras in order; every tapped channel, or only the kept ``channels``) →
        squared Mahalanobis distance per cell ``[N, 3, h, w]``.

        From here on the maps are numpy: on one frame each torch call on these few cells costs more than its
        arithmetic (the step's score, fusion, heatmap and bins take a fifth of the time in numpy). The distances
        are one compiled pass over the precision matrices' upper triangles (`_packed_mahalanobis`), about half the
        memory a stacked matmul over the full matrices reads, which also left the rest of the step running from a
        cold cache.
        """
        t = np.ascontiguousarray(taps.numpy() if isinstance(taps, torch.Tensor) else taps, np.float32)
        picked = self.channels if self.channels is not None and t.shape[1] != self.dim else self._own
        n3, _, h, w = t.shape
        out = np.empty((n3 // 3, 3, h, w), np.float32)
        _packed_mahalanobis(t, picked, self._mean_t, self._packed_t, out)
        return out

    def score(self, dmap: np.ndarray) -> np.ndarray:
        """Mean of the ``top_k`` largest cells per frame ``[N]``."""
        flat = np.ascontiguousarray(dmap.reshape(len(dmap), -1), np.float32)
        # compiled: in the step, after the distance pass, np.partition + mean ran from a cold cache
        return _top_k_means(flat, min(self.top_k, flat.shape[1]))

    def heatmap(self, dmap: np.ndarray, image_hw: tuple[int, int], extra: np.ndarray | None = None) -> np.ndarray:
        """One frame's map ``[3, h, w]`` → ``[H, 3W]``: the excess over the distance a nominal cell has on average
        (``C``, the dimension), plus ``extra`` per cell when given (the proximity term), cameras side by side,
        bilinearly upsampled like the Grad-CAM map (OpenCV's linear resize: the same half-pixel sampling)."""
        return upsample_cells(self.cell_map(dmap, extra), image_hw)

    def cell_map(self, dmap: np.ndarray, extra: np.ndarray | None = None) -> np.ndarray:
        """The heatmap before upsampling: ``[h, 3w]``, cameras side by side."""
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

        def __init__(self) -> None:
            self.n = 0
            self.s: torch.Tensor | None = None
            self.ss: torch.Tensor | None = None

        def add(self, taps: torch.Tensor) -> None:
            n3, c, h, w = taps.shape
            x = taps.view(n3 // 3, 3, c, h, w).permute(1, 3, 4, 0, 2).reshape(3 * h * w, n3 // 3, c).double()
            if self.s is None:
                self.s, self.ss = x.sum(1), torch.einsum("lnc,lnd->lcd", x, x)
            else:
                self.s += x.sum(1)
                self.ss += torch.einsum("lnc,lnd->lcd", x, x)
            self.n += n3 // 3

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
        np.savez(buf, mean=self.mean.astype(np.float32), precision=self.precision.astype(np.float32), **extra)
        write_atomic(Path(path), buf.getvalue())

    @staticmethod
    def load(d: dict, folder: str | Path) -> "PatchGaussian":
        with np.load(Path(folder) / d["file"]) as z:
            return PatchGaussian(tuple(d["grid"]), z["mean"], z["precision"], int(d["top_k"]), float(d["shrinkage"]),
                                 z["channels"] if "channels" in z.files else None)
