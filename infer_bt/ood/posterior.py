"""Detectors that score the bottleneck's posterior and localise by Grad-CAM of that score.

* `VIBKLDetector` (``vib_kl``) — the paper's: KL[q(z|o) ‖ N(0, I)], with Grad-CAM of the KL on the last conv
  layer, fused across the three cameras (`gradcam.fused_gradcam`), cut into left / middle / right bins.
* `MahalanobisDetector` (``mahalanobis``) — (μ − m)ᵀ P (μ − m) with m, P the mean and (shrunk) precision of μ on
  nominal frames: it rises where the KL falls (a black frame puts μ near the prior, far from where nominal frames
  put it). Differentiable in μ, so Grad-CAM works as for the KL.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from ..policy.model import VIBPolicy, kl_divergence
from .bins import bin_masses, otsu_masses
from .detector import GRADIENT, POSTERIOR, Detector, Evaluation, Forward, register
from .gradcam import fused_gradcam

BIN_RULES = ("share", "otsu")


class _GradCAMDetector(Detector):
    """A posterior score with its Grad-CAM heatmap; subclasses define `score`."""

    needs: ClassVar[frozenset[str]] = frozenset({POSTERIOR, GRADIENT})

    def __init__(self, bins: str = "share"):
        if bins not in BIN_RULES:
            raise ValueError(f"{self.kind}: bins must be one of {', '.join(BIN_RULES)}, not {bins!r}")
        self.bins = bins
        self.bins_measure = bins

    def score(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        with torch.enable_grad():
            kl = kl_divergence(fwd.mu, fwd.logvar)[0]
            score = self.score(fwd.mu, fwd.logvar)[0]
            heatmap = fused_gradcam(score, fwd.fm, model.cfg.image).numpy()
        masses = otsu_masses(heatmap) if self.bins == "otsu" else bin_masses(heatmap)
        return Evaluation(float(score.detach()), heatmap, masses, None, float(kl.detach()))

    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        return self.score(fwd.mu, fwd.logvar).detach().numpy()


@register
class VIBKLDetector(_GradCAMDetector):
    """The paper's detector: the VIB's KL, Grad-CAM of the KL for the bins.

    Args:
        bins: ``share`` (each bin's share of the heatmap mass against its nominal quantile) or ``otsu`` (the
            heatmap binarised at its Otsu threshold; each bin's share of the hot pixels, as the authors' code does).
    """

    kind = "vib_kl"
    aliases = ("kl",)

    def score(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        return kl_divergence(mu, logvar)

    def to_dict(self, folder: Path | None = None) -> dict:
        return {"kind": "kl"} if self.bins == "share" else {"kind": self.kind, "bins": self.bins}

    @classmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "VIBKLDetector":
        return cls(d.get("bins", "share"))


@register
class MahalanobisDetector(_GradCAMDetector):
    """The Mahalanobis distance of μ from the nominal frames' μ."""

    kind = "mahalanobis"

    def __init__(self, mean: np.ndarray, precision: np.ndarray, bins: str = "share"):
        super().__init__(bins)
        self.mean, self.precision = np.asarray(mean), np.asarray(precision)
        self._m = torch.as_tensor(self.mean, dtype=torch.float32)
        self._p = torch.as_tensor(self.precision, dtype=torch.float32)

    def score(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        d = mu - self._m
        return ((d @ self._p) * d).sum(-1)

    @staticmethod
    def fit(mu: np.ndarray, shrinkage: float = 0.01) -> "MahalanobisDetector":
        """From the posterior means ``[N, K]`` of nominal frames; the covariance shrunk toward its mean variance."""
        mu = np.asarray(mu, np.float64)
        cov = np.cov(mu.T)
        cov = (1 - shrinkage) * cov + shrinkage * np.trace(cov) / len(cov) * np.eye(len(cov))
        return MahalanobisDetector(mu.mean(0), np.linalg.inv(cov))

    def to_dict(self, folder: Path | None = None) -> dict:
        d = {"kind": self.kind, "mean": self.mean.tolist(), "precision": self.precision.tolist()}
        return d if self.bins == "share" else {**d, "bins": self.bins}

    @classmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "MahalanobisDetector":
        return cls(np.array(d["mean"]), np.array(d["precision"]), d.get("bins", "share"))
