"""The convolutional autoencoder (``ae``) and its variational twin (``vae``), one camera at a time.

Encoder: stride-2 conv + ELU blocks (its last block's map is the Grad-CAM target of vae_kl, 6 × 8 at the default
24 × 32 input, the policy's own grid), then a linear code. Decoder: the mirror, transposed convs, a sigmoid.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import BaselineConfig


def halving_convs(channels: tuple[int, ...], kernel: int) -> nn.Sequential:
    """Stride-2 conv + ELU blocks on RGB input, each halving the image (the baselines' encoders)."""
    layers: list[nn.Module] = []
    c_in = 3
    for c in channels:
        layers += [nn.Conv2d(c_in, c, kernel, stride=2, padding=(kernel - 1) // 2), nn.ELU()]
        c_in = c
    return nn.Sequential(*layers)


class ConvAutoencoder(nn.Module):
    """``[N, 3, h, w]`` one camera's pooled image in [0, 1] → (reconstruction, μ, logvar or None, feature map)."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.cfg = cfg
        self.variational = cfg.net == "vae"
        self.encoder = halving_convs(cfg.channels, 4)
        self.grid = cfg.grid(cfg.channels)
        flat = cfg.channels[-1] * self.grid[0] * self.grid[1]
        self.code = nn.Linear(flat, cfg.latent * (2 if self.variational else 1))
        self.expand = nn.Sequential(nn.Linear(cfg.latent, flat), nn.ELU())
        up: list[nn.Module] = []
        chans = list(cfg.channels[::-1]) + [3]
        for i, (a, b) in enumerate(zip(chans[:-1], chans[1:])):
            up += [nn.ConvTranspose2d(a, b, 4, stride=2, padding=1)]
            up += [nn.ELU()] if i < len(chans) - 2 else [nn.Sigmoid()]
        self.decoder = nn.Sequential(*up)

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(feature map ``[N, C, gh, gw]``, μ ``[N, latent]``, logvar or None)."""
        fm = self.encoder(x)
        return (fm, *self.code_of(fm))

    def code_of(self, fm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        stats = self.code(fm.flatten(1))
        if not self.variational:
            return stats, None
        mu, logvar = stats.chunk(2, dim=-1)
        return mu, logvar.clamp(-10.0, 6.0)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        c = self.cfg.channels[-1]
        return self.decoder(self.expand(z).view(len(z), c, *self.grid))

    def forward(self, x: torch.Tensor, sample: bool = False):
        fm, mu, logvar = self.encode(x)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if sample and logvar is not None else mu
        return self.decode(z), mu, logvar, fm
