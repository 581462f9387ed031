"""The VIB policy network.

The bottleneck sits between the visual encoder and everything temporal, so the KL — the OOD score — is a
function of the current frame only, and Grad-CAM of the KL needs gradients through the bottleneck head alone.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .config import PolicyConfig


def conv_blocks(channels: tuple[int, ...], in_channels: int = 3) -> nn.Sequential:
    """Stride-2 conv + ELU blocks on RGB input (5×5 first, then 3×3): the per-camera stack of the policy's encoder,
    and of the proximity net (same shapes, so the two can run as one grouped stack: `SharedPass`). ``in_channels``
    6: a view stacked with its goal view (``gnm``)."""
    layers: list[nn.Module] = []
    c_in = in_channels
    for i, c in enumerate(channels):
        k = 5 if i == 0 else 3
        layers += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2), nn.ELU()]
        c_in = c
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    """Shared per-camera CNN; returns the last conv feature map ``[B, cams, C, h, w]`` (the Grad-CAM target)."""

    def __init__(self, cfg: PolicyConfig, in_channels: int = 3):
        super().__init__()
        self.net = conv_blocks(cfg.channels, in_channels)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        b, cams = images.shape[:2]
        fm = self.net(images.flatten(0, 1))
        return fm.view(b, cams, *fm.shape[1:])


class VIBPolicy(nn.Module):
    """``images [B, cams, 3, H, W]`` (float in [0, 1]; cams = ``cfg.cameras``) → action, μ, logvar; optional GRU
    state for ``dec``."""

    goal_conditioned = False  # `GNMPolicy`: its input is each view stacked with a goal view

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        with torch.no_grad():
            fm = self.encoder(torch.zeros(1, cfg.cameras, 3, *cfg.image))
        self.fm_shape = tuple(fm.shape[2:])  # (C, h, w)
        cams = cfg.cameras
        if cfg.bottleneck == "per_camera":
            self.latent = cams * (cfg.latent // cams)
            self.head = nn.Sequential(nn.Flatten(2), nn.Linear(fm[0, 0].numel(), 2 * (cfg.latent // cams)))
        else:
            self.latent = cfg.latent
            self.head = nn.Sequential(nn.Flatten(1), nn.Linear(fm[0].numel(), 2 * cfg.latent))  # cameras × C × h × w
        self.gru = nn.GRU(self.latent, cfg.hidden, batch_first=True) if cfg.arch == "dec" else None
        dec_in = self.latent + (cfg.hidden if self.gru is not None else 0)
        self.decoder = nn.Sequential(nn.Linear(dec_in, cfg.hidden), nn.ELU(), nn.Linear(cfg.hidden, 2))
        # training-only proximity head (PolicyConfig.depth_weight): per-cell inverse depth from the last feature map
        self.depth_head = nn.Conv2d(self.fm_shape[0], 1, 1) if cfg.depth_weight > 0 else None

    def bottleneck(self, fm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Feature map ``[N, 3, C, h, w]`` → (μ, logvar), logvar clamped so exp() stays finite."""
        stats = self.head(fm)
        if self.cfg.bottleneck == "per_camera":  # [N, 3, 2k] -> μ, logvar [N, 3k], camera blocks in order
            mu, logvar = (x.flatten(1) for x in stats.chunk(2, dim=-1))
        else:
            mu, logvar = stats.chunk(2, dim=-1)
        logvar = logvar.clamp(self.cfg.logvar_min, self.cfg.logvar_max)
        return mu, logvar

    def decode(self, z: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``z [B, T, K]`` → normalised actions ``[B, T, 2]`` and the new GRU state."""
        if self.gru is None:
            return self.decoder(z), None
        h, state = self.gru(z, state)
        return self.decoder(torch.cat([z, h], dim=-1)), state

    def forward(self, images: torch.Tensor, state: torch.Tensor | None = None, sample: bool = False,
                with_depth: bool = False):
        """``images [B, T, 3, 3, H, W]`` → (actions ``[B, T, 2]``, μ, logvar ``[B, T, K]``, state); with
        ``with_depth`` also the depth head's per-cell inverse depth ``[B, T, 3, h, w]``."""
        b, t = images.shape[:2]
        fm = self.encoder(images.flatten(0, 1))
        mu, logvar = self.bottleneck(fm)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if sample else mu
        actions, state = self.decode(z.view(b, t, -1), state)
        out = actions, mu.view(b, t, -1), logvar.view(b, t, -1), state
        if not with_depth:
            return out
        if self.depth_head is None:
            raise ValueError("this model has no depth head (PolicyConfig.depth_weight is 0)")
        depth = self.depth_head(fm.flatten(0, 1)).view(b, t, self.cfg.cameras, *self.fm_shape[1:])
        return (*out, depth)


def kl_divergence(mu, logvar):
    """Closed-form KL[N(μ, diag σ²) ‖ N(0, I)], summed over the latent dimension.

    Takes torch tensors (training, Grad-CAM) or numpy arrays (the features step, where six torch calls on 64
    numbers cost several times numpy's): the same formula either way.
    """
    exp = torch.exp if isinstance(logvar, torch.Tensor) else np.exp
    return 0.5 * (mu * mu + exp(logvar) - 1.0 - logvar).sum(-1)


def to_input(images, device=None) -> torch.Tensor:
    """uint8 ``[..., 3, H, W, 3]`` (numpy or tensor) → float ``[..., 3, 3, H, W]`` in [0, 1]."""
    x = torch.as_tensor(images, device=device)
    return x.movedim(-1, -3).float().div_(255.0)
