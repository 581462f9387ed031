"""OOD scores: what the conformal band bounds.

* ``kl`` — the paper's score, KL[q(z|o) ‖ N(0, I)] of the bottleneck posterior.
* ``mahalanobis`` — (μ − m)ᵀ P (μ − m) with m, P the mean and (shrunk) precision of μ on nominal calibration
  frames. The KL *falls* for inputs that carry less information than usual (a black frame leaves bias activations
  only, so μ sits near the prior), while the distance of μ from where nominal frames put it rises. Differentiable
  in μ, so Grad-CAM works as for the KL.
* ``patch`` — the per-cell Gaussian of the encoder's features before the bottleneck (`PatchGaussian`): it still
  sees what the bottleneck drops (close side pedestrians, clutter), and its distance map is the heatmap.
* ``proximity`` — the patch score plus how much nearer than usual the proximity net (`ProximityScore`) sees
  something in any cell: what tells a close pedestrian's legs from the trunks they look like.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..policy.model import VIBPolicy, kl_divergence, to_input
from .patch import PatchGaussian, tapped_features
from .proximity import ProximityScore

KINDS = ("kl", "mahalanobis", "patch", "proximity")


@dataclass
class OODScore:
    kind: str = "kl"
    mean: np.ndarray | None = None
    precision: np.ndarray | None = None
    patch: PatchGaussian | None = None
    proximity: ProximityScore | None = None
    _m: torch.Tensor | None = field(init=False, repr=False, default=None)
    _p: torch.Tensor | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown OOD score {self.kind!r} (one of {', '.join(KINDS)})")
        if self.kind in ("patch", "proximity") and self.patch is None:
            raise ValueError(f"a {self.kind} score needs its fitted PatchGaussian")
        if self.kind == "proximity" and self.proximity is None:
            raise ValueError("a proximity score needs its fitted ProximityScore")
        self._m = torch.as_tensor(self.mean, dtype=torch.float32) if self.mean is not None else None
        self._p = torch.as_tensor(self.precision, dtype=torch.float32) if self.precision is not None else None

    @property
    def from_features(self) -> bool:
        """True when the score reads the encoder's features (and gives its own heatmap), not the posterior."""
        return self.kind in ("patch", "proximity")

    def features_score(self, dmap: np.ndarray, images: torch.Tensor | None = None,
                       z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """A features score per frame from the patch distance map ``dmap [N, 3, h, w]``; the proximity score also
        reads the camera images ``[N, 3, 3, H, W]`` (or a z map already computed from them). Returns (score ``[N]``,
        the proximity excess per cell ``[N, 3, h, w]`` or None, the patch score ``[N]``)."""
        patch = self.patch.score(dmap)
        if self.kind != "proximity":
            return patch, None, patch
        extra = self.proximity.excess(self.proximity.zmap(images) if z is None else z)
        return self.proximity.fuse(patch, extra), extra, patch

    def __call__(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """Score per row of ``mu``/``logvar`` ``[N, K]`` (posterior scores only)."""
        if self.kind == "kl":
            return kl_divergence(mu, logvar)
        if self.kind == "mahalanobis":
            d = mu - self._m
            return ((d @ self._p) * d).sum(-1)
        raise TypeError("the patch score reads features: use PatchGaussian.score(distance_map)")

    @staticmethod
    def fit_mahalanobis(mu: np.ndarray, shrinkage: float = 0.01) -> "OODScore":
        mu = np.asarray(mu, np.float64)
        cov = np.cov(mu.T)
        cov = (1 - shrinkage) * cov + shrinkage * np.trace(cov) / len(cov) * np.eye(len(cov))
        return OODScore("mahalanobis", mu.mean(0), np.linalg.inv(cov))

    def to_dict(self) -> dict:
        if self.kind == "kl":
            return {"kind": "kl"}
        if self.kind == "patch":
            return self.patch.to_dict()
        if self.kind == "proximity":
            return {**self.patch.to_dict(), "kind": "proximity", "proximity": self.proximity.to_dict()}
        return {"kind": self.kind, "mean": self.mean.tolist(), "precision": self.precision.tolist()}

    @staticmethod
    def from_dict(d: dict | None, folder: str | Path | None = None) -> "OODScore":
        """Inverse of `to_dict`; a patch score's arrays are read from ``folder`` (beside band.json)."""
        if not d or d["kind"] == "kl":
            return OODScore("kl")
        if d["kind"] in ("patch", "proximity"):
            if folder is None:
                raise ValueError(f"loading a {d['kind']} score needs the folder holding its arrays")
            prox = ProximityScore.from_dict(d["proximity"], folder) if d["kind"] == "proximity" else None
            return OODScore(d["kind"], patch=PatchGaussian.load(d, folder), proximity=prox)
        return OODScore(d["kind"], np.array(d["mean"]), np.array(d["precision"]))


@torch.no_grad()
def frame_scores(model: VIBPolicy, scores: dict[str, OODScore], images: np.ndarray, batch: int = 256,
                 accumulate: PatchGaussian.Accumulator | None = None) -> dict[str, np.ndarray]:
    """Every score in ``scores`` for every frame ``images [T, 3, H, W, 3]`` (per frame, one encoder pass per batch),
    keyed by score name, plus ``"mu"``: the posterior means (what the Mahalanobis score is fitted on).

    ``accumulate``, when given, also receives the frames' pooled features (for fitting a `PatchGaussian`).
    """
    out: dict[str, list[np.ndarray]] = {name: [] for name in scores}
    out["mu"] = []
    grid = model.fm_shape[1:]
    for i in range(0, len(images), batch):
        x = to_input(images[i : i + batch])
        fm, taps = tapped_features(model.encoder.net, x.flatten(0, 1), grid)
        mu, logvar = model.bottleneck(fm.view(x.shape[0], 3, *fm.shape[1:]))
        out["mu"].append(mu.numpy())
        if accumulate is not None:
            accumulate.add(taps)
        dmaps: dict[int, np.ndarray] = {}  # one distance map per PatchGaussian, however many scores share it
        zmaps: dict[int, np.ndarray] = {}  # and one z map per ProximityScore
        for name, sc in scores.items():
            if not sc.from_features:
                out[name].append(sc(mu, logvar).numpy())
                continue
            if id(sc.patch) not in dmaps:
                dmaps[id(sc.patch)] = sc.patch.distance_map(taps)
            z = None
            if sc.kind == "proximity":
                if id(sc.proximity) not in zmaps:
                    zmaps[id(sc.proximity)] = sc.proximity.zmap(x)
                z = zmaps[id(sc.proximity)]
            out[name].append(sc.features_score(dmaps[id(sc.patch)], z=z)[0])
    return {k: np.concatenate(v) for k, v in out.items()}
