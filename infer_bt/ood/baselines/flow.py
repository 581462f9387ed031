"""The density baseline (``flow``): a masked autoregressive flow (zuko's MAF) with a Gaussian prior over a small
embedding of the three cameras.

The embedding: each pooled camera pooled ``flow_pool``× more (24 × 32 → 12 × 16), the three flattened side by side,
then projected on the ``flow_dims`` leading principal components of the demonstrations and whitened (the PCA is
fitted with the flow, on the same frames). The score is the negative log-likelihood of that embedding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
import zuko
from torch import nn

from .config import BaselineConfig


class FlowModel(nn.Module):
    """``images [N, 3 cams, 3, h, w]`` (pooled, in [0, 1]) → negative log-likelihood ``[N]``."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.cfg = cfg
        h, w = cfg.input_hw
        d_in = 3 * 3 * (h // cfg.flow_pool) * (w // cfg.flow_pool)
        self.register_buffer("mean", torch.zeros(d_in))
        self.register_buffer("components", torch.zeros(cfg.flow_dims, d_in))  # rows scaled by 1 / sqrt(variance)
        self.flow = zuko.flows.MAF(cfg.flow_dims, 0, transforms=cfg.flow_transforms, hidden_features=cfg.flow_hidden)

    def flat(self, images: torch.Tensor) -> torch.Tensor:
        x = F.avg_pool2d(images.flatten(0, 1), self.cfg.flow_pool) if self.cfg.flow_pool > 1 else images.flatten(0, 1)
        return x.reshape(len(images), -1)

    def fit_pca(self, flat: torch.Tensor) -> None:
        """The whitened principal components of ``flat [N, d_in]`` (the training frames' `flat`)."""
        mean = flat.mean(0)
        _, s, v = torch.linalg.svd(flat - mean, full_matrices=False)
        std = s[: self.cfg.flow_dims] / max(len(flat) - 1, 1) ** 0.5
        self.mean.copy_(mean)
        self.components.copy_(v[: self.cfg.flow_dims] / std.clamp_min(1e-6)[:, None])

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        return (self.flat(images) - self.mean) @ self.components.T

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return -self.flow().log_prob(self.embed(images))
