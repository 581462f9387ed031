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
    edges: ClassVar[tuple[float, float] | None] = None  # Otsu bins' band edges (None: the thirds; `ood.authors`)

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
        masses = otsu_masses(heatmap, self.edges) if self.bins == "otsu" else bin_masses(heatmap)
        return Evaluation(float(score.detach()), heatmap, masses, None, float(kl.detach()))

    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        return self.score(fwd.mu, fwd.logvar).detach().numpy()


def camera_kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """The KL of each camera's block of latents ``[N, 3]`` (a ``per_camera`` bottleneck: blocks in camera order)."""
    terms = 0.5 * (mu * mu + torch.exp(logvar) - 1.0 - logvar)
    return terms.view(len(mu), 3, -1).sum(-1)


@register
class VIBKLDetector(_GradCAMDetector):
    """The paper's detector: the VIB's KL, Grad-CAM of the KL for the bins.

    Args:
        bins: ``share`` (each bin's share of the heatmap mass against its nominal quantile) or ``otsu`` (the
            heatmap binarised at its Otsu threshold; each bin's share of the hot pixels, as the authors' code does).
        camera_stats: for a ``per_camera`` bottleneck, the nominal mean and std of each camera's KL ``([3], [3])``:
            the score is then the largest standardised deviation of a camera's KL from its nominal mean, either way
            (a side camera's latents change alone when something appears in that camera only). None: the KL.
    """

    kind = "vib_kl"
    reads_kl = True
    help = "the paper's: the VIB's KL, Grad-CAM of the KL for the bins"
    aliases = ("kl",)
    rank = 1
    two_sided = True
    goal_policies = True
    change_channel = False

    @classmethod
    def from_calibration(cls, calib) -> "VIBKLDetector":
        cfg = calib.config
        if not cfg.vib_kl_per_camera:
            return cls(cfg.vib_kl_bins)
        if calib.model.cfg.bottleneck != "per_camera":
            raise ValueError("vib_kl_per_camera needs a model with a per_camera bottleneck")
        return cls.fit_cameras(calib.fit_part(calib.camera_kls), cfg.vib_kl_bins)

    def calibration_scores(self, calib) -> list[np.ndarray]:
        if self.camera_stats is None:
            return calib.kls
        mean, std = self.camera_stats
        return [np.abs((c - mean) / np.maximum(std, 1e-6)).max(1) for c in calib.camera_kls]

    def calibration_smoothing(self, config) -> float | None:
        return config.vib_kl_smoothing

    def __init__(self, bins: str = "share", camera_stats: tuple | None = None):
        super().__init__(bins)
        self.camera_stats = None
        if camera_stats is not None:
            mean, std = (np.asarray(x, float) for x in camera_stats)
            self.camera_stats = (mean, std)
            self._cm = torch.as_tensor(mean, dtype=torch.float32)
            self._cs = torch.as_tensor(np.maximum(std, 1e-6), dtype=torch.float32)

    def score(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        if self.camera_stats is None:
            return kl_divergence(mu, logvar)
        return ((camera_kl(mu, logvar) - self._cm).abs() / self._cs).max(-1).values

    @staticmethod
    def fit_cameras(camera_kls: np.ndarray, bins: str = "share") -> "VIBKLDetector":
        """From the per-camera KLs ``[N, 3]`` of nominal frames."""
        k = np.asarray(camera_kls, float)
        return VIBKLDetector(bins, (k.mean(0), k.std(0)))

    def to_dict(self, folder: Path | None = None) -> dict:
        if self.bins == "share" and self.camera_stats is None:
            return {"kind": "kl"}  # what band.json files have always said for the paper's KL
        d: dict = {"kind": self.kind, "bins": self.bins}
        if self.camera_stats is not None:
            d["camera_mean"], d["camera_std"] = (x.tolist() for x in self.camera_stats)
        return d

    @classmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "VIBKLDetector":
        stats = (d["camera_mean"], d["camera_std"]) if "camera_mean" in d else None
        return cls(d.get("bins", "share"), stats)


@register
class MahalanobisDetector(_GradCAMDetector):
    """The Mahalanobis distance of μ from the nominal frames' μ."""

    kind = "mahalanobis"
    help = "the Mahalanobis distance of the posterior mean from the nominal frames'"
    rank = 3
    goal_policies = True

    @classmethod
    def from_calibration(cls, calib) -> "MahalanobisDetector":
        return cls.fit(calib.fit_part(calib.mus))

    def calibration_scores(self, calib) -> list[np.ndarray]:
        return [self.score(torch.from_numpy(m), None).numpy() for m in calib.mus]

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
