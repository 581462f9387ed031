"""What detectors read from the policy encoder's forward pass: every conv block's output, pooled to one cell grid."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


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


def encoder_taps(model, x: torch.Tensor, grid: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """A policy encoder's pass over ``x [N, 3, ch, H, W]`` with its taps: (the feature map the bottleneck reads
    ``[N, 3, C, h, w]``, the taps ``[N·3, ΣC, h, w]``). A goal-conditioned encoder (`GoalEncoder`: each camera's view
    and goal view, 6 channels) is tapped on the view alone, so a detector on the taps judges what the cameras see
    whatever the goal; its goal views go through the same CNN untapped, and the two are fused as its forward does."""
    if hasattr(model, "tapped_pass"):  # a wrapped module (`ModulePolicy`): its hooks give the taps
        return model.tapped_pass(x, grid)
    enc = model.encoder
    if getattr(model, "goal_conditioned", False):
        view, taps = tapped_features(enc.net, x[:, :, :3].flatten(0, 1), grid)
        return enc.fuse(view.view(*x.shape[:2], *view.shape[1:]), enc.features(x[:, :, 3:])), taps
    fm, taps = tapped_features(enc.net, x.flatten(0, 1), grid)
    return fm.view(*x.shape[:2], *fm.shape[1:]), taps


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
