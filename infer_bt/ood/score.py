"""OOD scores computed from the bottleneck posterior q(z|o) = N(μ, diag σ²).

* ``kl`` — the paper's score, KL[q(z|o) ‖ N(0, I)].
* ``mahalanobis`` — (μ − m)ᵀ P (μ − m) with m, P the mean and (shrunk) precision of μ on nominal calibration
  frames. Measured here, the KL *falls* for inputs that carry less information than usual (a black frame leaves
  bias activations only, so μ sits near the prior: AUROC 0.0 for sensor failure, 0.14 for novel styles), while
  the distance of μ from where nominal frames put it rises for them (1.00 and 0.96). Both are differentiable in
  μ, so Grad-CAM works the same way for either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..policy.model import kl_divergence


@dataclass
class OODScore:
    kind: str = "kl"
    mean: np.ndarray | None = None
    precision: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("kl", "mahalanobis"):
            raise ValueError(f"unknown OOD score {self.kind!r}")
        self._m = torch.as_tensor(self.mean, dtype=torch.float32) if self.mean is not None else None
        self._p = torch.as_tensor(self.precision, dtype=torch.float32) if self.precision is not None else None

    def __call__(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """Score per row of ``mu``/``logvar`` ``[N, K]``."""
        if self.kind == "kl":
            return kl_divergence(mu, logvar)
        d = mu - self._m
        return ((d @ self._p) * d).sum(-1)

    @staticmethod
    def fit_mahalanobis(mu: np.ndarray, shrinkage: float = 0.01) -> "OODScore":
        mu = np.asarray(mu, np.float64)
        cov = np.cov(mu.T)
        cov = (1 - shrinkage) * cov + shrinkage * np.trace(cov) / len(cov) * np.eye(len(cov))
        return OODScore("mahalanobis", mu.mean(0), np.linalg.inv(cov))

    def to_dict(self) -> dict:
        if self.kind == "kl":
            return {"kind": "kl"}
        return {"kind": self.kind, "mean": self.mean.tolist(), "precision": self.precision.tolist()}

    @staticmethod
    def from_dict(d: dict | None) -> "OODScore":
        if not d or d["kind"] == "kl":
            return OODScore("kl")
        return OODScore(d["kind"], np.array(d["mean"]), np.array(d["precision"]))
