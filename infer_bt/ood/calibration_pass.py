"""What every detector is fitted from: one shared pass over the nominal calibration episodes.

`training.calibrate` builds one `CalibrationPass` and asks each registered detector kind to fit itself from it
(`Detector.from_calibration`) and to score every episode (`Detector.calibration_scores`). The pass runs the
policy's encoder once per frame and keeps what several detectors read: the posterior's KL and μ per frame, each
camera's KL (for a ``per_camera`` bottleneck), and the running sums of the tapped features on the fit episodes (for
the patch Gaussians). A detector built on another one asks for it with `fitted` (the proximity detector reuses the
patch Gaussians and their scores); `scores` caches every kind's per-episode scores, which the onset channel and the
bands read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch

from ..policy.model import VIBPolicy, kl_divergence, to_input
from .detector import DETECTORS, Detector
from .features import encoder_taps
from .patch import PatchGaussian
from .posterior import camera_kl

BATCH = 256  # frames per forward pass


def _silent(stage: str, i: int, n: int) -> None:
    """The progress callback when the caller gave none."""


@dataclass
class CalibrationPass:
    """The shared statistics of one calibration, and the detectors fitted from them so far.

    Attributes:
        model: the policy being calibrated.
        episodes: every nominal episode (`data.episodes.Episode`), fit and held-out.
        fit_idx: which episodes detectors are fitted on (the others give the held-out rates).
        config: the calibration's settings (`training.CalibrationConfig`: ``patch_top_k``, ``vib_kl_bins``, …).
        proximity: the trained proximity net, or None (the proximity detector is then not fitted).
        trained: detectors whose nets were trained before calibration (the paper's baselines), by kind.
        progress: ``(stage, i, n)`` as the pass and the scores advance.
    """

    model: VIBPolicy
    episodes: list
    fit_idx: np.ndarray
    config: Any
    proximity: Any = None
    trained: dict[str, Detector] = field(default_factory=dict)
    progress: Callable[[str, int, int], None] = _silent
    kls: list[np.ndarray] = field(default_factory=list)  # per episode, the posterior's KL per frame
    mus: list[np.ndarray] = field(default_factory=list)  # per episode, μ per frame
    camera_kls: list[np.ndarray | None] = field(default_factory=list)  # per episode, each camera's KL (per_camera)
    taps: Any = None  # the patch Gaussians' running sums over the fit episodes (`PatchGaussian.Accumulator`)
    detectors: dict[str, Detector] = field(default_factory=dict)  # fitted so far, by kind
    scores: dict[str, list[np.ndarray]] = field(default_factory=dict)  # per kind, per episode

    def run(self, taps: bool) -> None:
        """The one forward pass over every episode: the posterior per frame, and (``taps``) the tapped features'
        running sums over the fit episodes."""
        fit_set = set(np.asarray(self.fit_idx).tolist())
        acc = PatchGaussian.Accumulator(self.model.cfg.cameras) if taps else None
        grid = self.model.fm_shape[1:]
        per_camera = bool(getattr(self.config, "vib_kl_per_camera", False))
        for i, ep in enumerate(self.episodes):
            k, m, c = [], [], []
            for j in range(0, len(ep.images), BATCH):
                x = to_input(ep.images[j : j + BATCH])
                with torch.no_grad():
                    fm, t = encoder_taps(self.model, x, grid) if taps else (self.model.encoder(x), None)
                    mu, logvar = self.model.bottleneck(fm)
                if i in fit_set and t is not None:
                    acc.add(t)
                k.append(kl_divergence(mu, logvar).numpy())
                m.append(mu.numpy())
                if per_camera:
                    c.append(camera_kl(mu, logvar).numpy())
            self.kls.append(np.concatenate(k))
            self.mus.append(np.concatenate(m))
            self.camera_kls.append(np.concatenate(c) if c else None)
            self.progress("features", i + 1, len(self.episodes))
        self.taps = acc

    def fit_part(self, per_episode: list) -> np.ndarray:
        """The fit episodes' rows of a per-episode list, concatenated."""
        return np.concatenate([per_episode[i] for i in self.fit_idx])

    def fitted(self, kind: str) -> Detector | None:
        """The detector ``kind`` fitted from this pass (fitting it now if it was not yet), with its scores in
        `scores`; None when it cannot be fitted from what this calibration has."""
        if kind not in self.detectors:
            det = DETECTORS[kind].from_calibration(self)
            if det is None:
                return None
            self.scores[kind] = det.calibration_scores(self)
            self.detectors[kind] = det
        return self.detectors[kind]

    def episode_scores(self, det: Detector, stage: str) -> list[np.ndarray]:
        """``det``'s score of every frame of every episode, straight from the images."""
        out = []
        for i, ep in enumerate(self.episodes):
            out.append(det.scores(self.model, ep.images))
            self.progress(stage, i + 1, len(self.episodes))
        return out
