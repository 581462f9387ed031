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

import io
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numba
import numpy as np
import torch
import torch.nn.functional as F
from numpy.lib.stride_tricks import as_strided
from torch import nn

from .. import __version__
from ..compile_cache import cache_for
from ..policy.model import conv_blocks
from ..specfile import write_atomic
from .patch import _top_k_means, pool_to

CACHE = cache_for(__file__)  # numba cannot cache everywhere: see compile_cache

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


class NumpyHead:
    """The proximity net's head (full-height column conv, k×k conv, 1×1 conv) as numpy matmuls, for one frame's
    three cameras at inference.

    On a 6 × 8 grid each torch conv costs more in call overhead than in arithmetic. The k×k conv reads the conv
    features and the column summary, which is the same down every row: its features half runs as one matmul on
    an im2col buffer, its column half once per column and kernel row, and each output row sums the kernel rows
    that fall inside the grid (zero padding). Equal to `ProximityNet.from_features` up to float rounding (tested);
    weights are read once, so build it after training.
    """

    def __init__(self, net: "ProximityNet"):
        col, conv, out = net.column, net.head[0], net.head[2]
        o, c, h, _ = col.weight.shape
        k = conv.kernel_size[0]
        self.k = k
        self.col_w = np.ascontiguousarray(col.weight.detach().numpy()[..., 0].reshape(o, c * h).T)  # [C·h, C]
        self.col_b = col.bias.detach().numpy().copy()
        w = conv.weight.detach().numpy()  # [O, 2C, k, k]: the features' C channels, then the column's
        # im2col order (kernel row, kernel column, channel) -> O, then the conv's bias against a column of ones
        self.feat_w = np.concatenate([w[:, :c].transpose(2, 3, 1, 0).reshape(k * k * c, -1), conv.bias.detach().numpy()[None]])
        # (kernel column, channel) -> (kernel row, O): one matmul gives every kernel row's column term
        self.col_conv_w = np.ascontiguousarray(w[:, c:].transpose(3, 1, 2, 0).reshape(k * c, k * w.shape[0]))
        r = np.arange(h)[:, None] + np.arange(k)[None] - k // 2
        self.rows = ((r >= 0) & (r < h)).astype(np.float32)  # [h, k]: kernel rows inside the grid per output row
        self.out_w = np.ascontiguousarray(out.weight.detach().numpy()[:, :, 0, 0].T)  # [O, 1]
        self.out_b = np.float32(out.bias.detach().numpy()[0])
        self._buffers: tuple | None = None  # per batch size: zero-bordered inputs and their window views

    @staticmethod
    def _elu(x: np.ndarray) -> np.ndarray:
        neg = np.expm1(np.minimum(x, 0.0))  # max(x, 0) + expm1(min(x, 0)) is ELU exactly
        return np.maximum(x, 0.0, out=x).__iadd__(neg)

    def _buffers_for(self, n: int, c: int, h: int, w: int) -> tuple:
        """Zero-bordered buffers for the features and the column summary, with strided views of every k×k
        (k×1) window: filling the im2col buffer is then one copy, not k² (each numpy call in the step starts
        from a cold cache, so fewer calls is faster)."""
        if self._buffers is None or self._buffers[0].shape[0] != n:
            k, r = self.k, self.k // 2
            pad = np.zeros((n, h + 2 * r, w + 2 * r, c), np.float32)
            cols = np.ones((n, h, w, k * k * c + 1), np.float32)  # the last column stays 1 (the bias)
            col_pad = np.zeros((n, w + 2 * r, c), np.float32)
            s, cs = pad.strides, col_pad.strides
            windows = as_strided(pad, (n, h, w, k, k, c), (s[0], s[1], s[2], s[1], s[2], s[3]), writeable=False)
            col_windows = as_strided(col_pad, (n, w, k, c), (cs[0], cs[1], cs[1], cs[2]), writeable=False)
            self._buffers = (pad, cols, col_pad, windows, col_windows)
        return self._buffers

    def __call__(self, a: np.ndarray) -> np.ndarray:
        """The conv blocks' output ``a [N, C, h, w]`` (float32) → the estimate per cell ``[N, h, w]``."""
        n, c, h, w = a.shape
        k, r = self.k, self.k // 2
        pad, cols, col_pad, windows, col_windows = self._buffers_for(n, c, h, w)
        col = self._elu(a.transpose(0, 3, 1, 2).reshape(n * w, c * h) @ self.col_w + self.col_b)  # [N·w, C]
        col_pad[:, r : r + w] = col.reshape(n, w, c)
        per_row = (col_windows.reshape(n * w, k * c) @ self.col_conv_w).reshape(n, w, k, -1)  # [N, w, kernel row, O]
        col_term = np.matmul(self.rows, per_row).transpose(0, 2, 1, 3)  # [N, h, w, O]
        pad[:, r : r + h, r : r + w] = a.transpose(0, 2, 3, 1)
        cols[..., :-1].reshape(n, h, w, k, k, c)[...] = windows  # splitting the last axis: a view of cols
        hidden = (cols.reshape(n * h * w, -1) @ self.feat_w).reshape(n, h, w, -1)
        hidden += col_term
        hidden = self._elu(hidden.reshape(n * h * w, -1))
        return (hidden @ self.out_w).reshape(n, h, w) + self.out_b


class SharedPass(nn.Module):
    """The policy encoder's conv blocks and the proximity net's as one stack of grouped convolutions.

    Both read the same camera images through blocks of the same shapes, so each block runs as one conv call with
    both nets' filters (the first on the shared input, the later ones with ``groups=2``) instead of two. Outputs
    equal the separate passes up to float rounding. It pays over whole runs more than in the isolated step
    (docs/results.md).
    """

    def __init__(self, policy_net: nn.Sequential, prox: ProximityNet):
        super().__init__()
        a = [m for m in policy_net if isinstance(m, nn.Conv2d)]
        b = [m for m in prox.encoder if isinstance(m, nn.Conv2d)]
        if not SharedPass.compatible(policy_net, prox):
            raise ValueError("the policy encoder and the proximity net have different block shapes")
        self.split = [c.out_channels for c in a]
        self.convs = nn.ModuleList()
        for i, (ca, cb) in enumerate(zip(a, b)):
            conv = nn.Conv2d(ca.in_channels * (1 if i == 0 else 2), 2 * ca.out_channels, ca.kernel_size, ca.stride,
                             ca.padding, groups=1 if i == 0 else 2)
            with torch.no_grad():
                conv.weight.copy_(torch.cat([ca.weight, cb.weight], 0))
                conv.bias.copy_(torch.cat([ca.bias, cb.bias], 0))
            self.convs.append(conv)
        self.prox = prox
        self.head = NumpyHead(prox)
        for p in self.parameters():
            p.requires_grad_(False)

    @staticmethod
    def compatible(policy_net: nn.Sequential, prox: ProximityNet) -> bool:
        def shape(net):
            return [(m.in_channels, m.out_channels, m.kernel_size, m.stride, m.padding) if isinstance(m, nn.Conv2d)
                    else type(m) for m in net]
        return prox.cfg.downsample == 1 and shape(policy_net) == shape(prox.encoder)

    def _blocks(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for conv in self.convs:
            x = F.elu(conv(x), inplace=True)  # the conv's fresh output: no second buffer
            out.append(x)
        return out

    def pooled(self, x: torch.Tensor, grid: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x [N, 3, H, W]`` → (the policy encoder's last feature map, its blocks pooled to ``grid`` as
        `pooled_taps` gives them, and the proximity net's last block, for `estimate`).

        Each block is pooled with both nets' channels and the policy's sliced off after: picking channels before
        pooling (``index_select``) copied every block and cost several times as long.
        The head is left to `estimate` so the caller can run it with its other numpy work.
        """
        both = self._blocks(x)
        taps = torch.cat([pool_to(b, grid)[:, :c] for b, c in zip(both, self.split)], 1)
        return both[-1][:, : self.split[-1]], taps, both[-1][:, self.split[-1]:]

    def estimate(self, prox_features: torch.Tensor) -> np.ndarray:
        """The proximity net's estimate ``[N, h, w]`` from its last block (`pooled`'s third output)."""
        return self.head(prox_features.numpy())


# -- training data ---------------------------------------------------------------------------------------------


def proximity_frames(episodes: int, seed: int = 0, steps: int = 160, every: int = 4, length_m: float = 40.0,
                     rig=None, on_progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames with inverse-depth labels along expert drives in training-split worlds: at each sampled pose one
    nominal frame and one with 1-3 random static objects 0.35-3 m around the robot (deterministic for a seed).

    Returns:
        (images ``uint8 [N, 3, H, W, 3]``, inverse depth per cell ``float16 [N, 3, h, w]``).
    """
    from ..data.collect import episode_world
    from ..sim.expert import Expert
    from ..sim.render import CameraRig
    from ..sim.robot import SimRobot, pooled_inverse_depth
    from ..sim.world import INF_SPLIT, Kind

    images, labels = [], []
    for e in range(episodes):
        spec, wseed = episode_world(seed, "train", 10_000 + e, None, length_m, 12.0)
        robot = SimRobot(spec, seed=wseed, rig=rig or CameraRig())
        world, style = robot.world, robot.world.style
        expert = Expert(world.route)
        rng = np.random.default_rng([wseed, 77])
        palette = np.array([style.trunk, style.pillar, *style.walls, *style.clutter, style.hedge, style.bench], float)
        for tick in range(steps):
            if tick >= 10 and tick % every == 0:
                pose = robot.pose.copy()
                dynamic = robot.crowd.dynamic(pose[:2])
                for placed in (False, True):
                    mark = world.mark()
                    if placed:
                        for _ in range(int(rng.integers(1, 4))):
                            bearing, r = np.radians(rng.uniform(-95, 95)), rng.uniform(0.35, 3.0)
                            c = pose[:2] + r * np.array([np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)])
                            colour = (np.clip(palette[rng.integers(len(palette))] * rng.uniform(0.7, 1.3), 0, 255)
                                      if rng.random() < 0.8 else rng.uniform(0, 255, 3))
                            colour = tuple(float(v) for v in colour)
                            if rng.random() < 0.6:
                                world.add_cylinders(c, rng.uniform(0.04, 0.25), (0.0, rng.uniform(0.4, 5.0)), (colour,) * 3,
                                                    (INF_SPLIT, INF_SPLIT), Kind.CLUTTER)
                            else:
                                world.add_box(c[0], c[1], rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0), rng.uniform(0, np.pi),
                                              rng.uniform(0.3, 2.0), colour)
                    im, depth = robot.renderer.render_with_depth(pose, dynamic)
                    images.append(im)
                    labels.append(pooled_inverse_depth(depth, CELL))
                    world.restore(mark)
            robot.command(*expert.act(robot.pose, robot.pedestrian_states()))
        if on_progress:
            on_progress(e + 1, episodes)
    return np.stack(images), np.stack(labels)


# -- training --------------------------------------------------------------------------------------------------


def colour_jitter(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Per-image channel gains (0.6-1.4), a brightness offset (±0.15) and, for half the images, a channel shuffle."""
    n = x.shape[0]
    gain = torch.empty(n, 3, 1, 1).uniform_(0.6, 1.4, generator=gen)
    offset = torch.empty(n, 1, 1, 1).uniform_(-0.15, 0.15, generator=gen)
    x = (x * gain + offset).clamp(0, 1)
    shuffle = torch.rand(n, generator=gen) < 0.5
    if shuffle.any():
        x[shuffle] = x[shuffle][:, torch.randperm(3, generator=gen)]
    return x


def train_proximity(images: np.ndarray, labels: np.ndarray, cfg: ProximityConfig | None = None, epochs: int = 16,
                    seed: int = 0, batch: int = 256, lr: float = 2e-3, threads: int = 2, val_frames: int = 1300,
                    on_epoch: Callable[[dict], None] | None = None) -> tuple[ProximityNet, dict]:
    """Mean-squared error on the per-cell inverse depth, one camera image per sample, colour-jittered; one-cycle
    learning rate. Deterministic for a seed and thread count. Returns the net and its metrics (validation MSE and
    correlation on held-out frames)."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    cfg = cfg or ProximityConfig()
    net = ProximityNet(cfg)
    x = torch.from_numpy(np.ascontiguousarray(images)).flatten(0, 1)  # [N·3, H, W, 3] uint8
    y = torch.from_numpy(labels.astype(np.float32)).flatten(0, 1).clamp(max=cfg.cap)
    n_val = min(val_frames * 3, len(x) // 5)
    order = torch.randperm(len(x), generator=gen)
    val, fit = order[:n_val], order[n_val:]
    steps = epochs * ((len(fit) + batch - 1) // batch)
    opt = torch.optim.Adam(net.parameters(), lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=max(steps, 1))

    def prep(idx: torch.Tensor) -> torch.Tensor:
        return x[idx].permute(0, 3, 1, 2).float().div_(255.0)

    metrics: dict = {"epochs": epochs, "frames": len(images), "seed": seed, "history": []}
    t0 = time.time()
    for epoch in range(epochs):
        net.train()
        total = 0.0
        for i in range(0, len(fit), batch):
            idx = fit[i : i + batch]
            loss = F.mse_loss(net(colour_jitter(prep(idx), gen)), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
        fit = fit[torch.randperm(len(fit), generator=gen)]
        net.eval()
        with torch.no_grad():
            pred = torch.cat([net(prep(val[i : i + 1024])) for i in range(0, len(val), 1024)])
        row = {"epoch": epoch + 1, "train_mse": total / max(len(fit), 1), "val_mse": float(F.mse_loss(pred, y[val])),
               "val_corr": float(np.corrcoef(pred.numpy().ravel(), y[val].numpy().ravel())[0, 1])}
        metrics["history"].append(row)
        if on_epoch:
            on_epoch(row)
    metrics.update(metrics["history"][-1] if metrics["history"] else {})
    metrics["train_minutes"] = (time.time() - t0) / 60
    return net.eval(), metrics


def save_proximity(path: str | Path, net: ProximityNet, metrics: dict, data: dict) -> None:
    """A checkpoint that carries its config, how its data was made, the code version and the metrics."""
    buf = io.BytesIO()
    torch.save({"config": net.cfg.to_dict(), "state_dict": net.state_dict(), "data": data, "metrics": metrics,
                "code_version": __version__}, buf)
    write_atomic(Path(path), buf.getvalue())


def load_proximity(path: str | Path) -> ProximityNet:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    net = ProximityNet(ProximityConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["state_dict"])
    for p in net.parameters():
        p.requires_grad_(False)
    return net.eval()


# -- the score -------------------------------------------------------------------------------------------------


# Compiled at import, like the patch score's kernels (`ood.patch`): see the note there on SciPy's BLAS.
@numba.njit("UniTuple(float32, 2)(float32[:, :, ::1], float32[:, :, ::1], float32[:, :, ::1], float32[:, :, ::1], "
            "float32, float32, int64, float32, float64[:, ::1], float32[:, ::1], float64[::1])", cache=CACHE, nogil=True)
def _frame_tail(dmap, estimate, mean, std, offset, weight, k, dim, bin_w, cells, masses):  # pragma: no cover - compiled
    """One frame's proximity score, heatmap cells and bin masses in one compiled pass: what `PatchGaussian.score`,
    `standardise`, `excess`, `fuse`, `PatchGaussian.cell_map` and ``bin_weights @ cells`` give, in that order of
    float32 operations (tested equal to them: they stay the batch path's). Returns (fused score, patch score); fills ``cells [h, 3w]`` and
    ``masses [3]``."""
    cams, h, w = dmap.shape
    patch = _top_k_means(dmap.reshape((1, dmap.size)), k)[0]  # `PatchGaussian.score`'s own compiled function
    nearest = np.float32(0.0)
    for c in range(cams):
        for r in range(h):
            for q in range(w):
                z = (estimate[c, r, q] - mean[c, r, q]) / std[c, r, q]
                excess = weight * max(z - offset, np.float32(0.0))
                nearest = max(nearest, excess)
                cells[r, c * w + q] = max(dmap[c, r, q] - dim, np.float32(0.0)) + excess
    flat = cells.ravel()
    for b in range(bin_w.shape[0]):
        m = 0.0
        for j in range(flat.size):
            m += bin_w[b, j] * flat[j]
        masses[b] = m
    return patch + nearest, patch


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

        The batch path's numpy calls, compiled into one: each of those calls started from a cold cache in the step.
        """
        _, h, w = dmap.shape
        cells = np.empty((h, 3 * w), np.float32)
        masses = np.empty(len(bin_w))
        fused, patch = _frame_tail(np.ascontiguousarray(dmap, np.float32), np.ascontiguousarray(estimate, np.float32),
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
