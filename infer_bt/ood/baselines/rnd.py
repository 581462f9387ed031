"""Random network distillation on observation + action (``rnd``): a predictor regresses a fixed random network.

Both nets read the three pooled cameras (a shared per-camera conv stack, flattened side by side) and the
normalised action (v, ω); the target's weights are drawn once from the seed and never trained. The score is the
predictor's squared error, which stays small only where the predictor was trained: on the demonstrations.
"""

from __future__ import annotations

import torch
from torch import nn

from .autoencoder import halving_convs
from .config import BaselineConfig


class RNDNet(nn.Module):
    """``images [N, 3 cams, 3, h, w]``, ``action [N, 2]`` → ``[N, rnd_out]``."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.conv = halving_convs(cfg.rnd_channels, 3)
        gh, gw = cfg.grid(cfg.rnd_channels)
        flat = 3 * cfg.rnd_channels[-1] * gh * gw
        self.head = nn.Sequential(nn.Linear(flat + 2, cfg.rnd_hidden), nn.ELU(), nn.Linear(cfg.rnd_hidden, cfg.rnd_out))

    def forward(self, images: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        f = self.conv(images.flatten(0, 1)).reshape(len(images), -1)
        return self.head(torch.cat([f, action], 1))


class RND(nn.Module):
    """The fixed target and the trained predictor."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.cfg = cfg
        self.target = RNDNet(cfg)
        self.predictor = RNDNet(cfg)
        for p in self.target.parameters():
            p.requires_grad_(False)

    def forward(self, images: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The squared prediction error per frame ``[N]``."""
        return (self.predictor(images, action) - self.target(images, action)).pow(2).mean(1)
