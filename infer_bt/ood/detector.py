"""The detector interface: what every OOD detector reads from the policy's forward pass and what it returns.

A detector declares what it reads (`Detector.needs`): the posterior μ / logvar, the encoder's last feature map
(with a gradient, for Grad-CAM), every block's output pooled to the cell grid (the taps), the camera images, the
action the policy decoded from them. The policy runs its forward once with those taps (`Detector.encode`, which a
detector may replace with a fused pass of its own), decodes the action, and hands the pass to `Detector.evaluate`,
which returns an `Evaluation`: the
score, the heatmap ``[H, 3W]`` and its left / middle / right bin masses. `Alarm` then turns the score into a flag,
the same way for every detector.

A detector fits itself from the shared calibration pass (`from_calibration` and `calibration_scores`, reading a
`calibration_pass.CalibrationPass`), writes its arrays into a model folder (`to_dict`), and is read back by
`load_detector` from its band.json entry. Each kind declares what calibration needs to know of it (``help``, its
band's sidedness, whether it serves goal-conditioned policies, whether it gets the change channel, whether its
net is trained first) as class attributes, and registers itself with `register`. So a new detector is a subclass
in its own module (or a test file, or a package's ``infer_bt.detectors`` entry point, `detectors.registry`):
neither `training.calibrate` nor `OODAwarePolicy.step` names a kind.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from ..policy.model import VIBPolicy, kl_divergence, to_input
from .features import encoder_taps

POSTERIOR = "posterior"  # μ, logvar of the bottleneck
GRADIENT = "gradient"  # the last feature map retained with requires_grad, the bottleneck run under autograd
TAPS = "taps"  # every conv block's output pooled to the cell grid
IMAGES = "images"  # the camera images in [0, 1]
ACTION = "action"  # the policy's normalised action of this tick (``Forward.extra["action"]`` ``[N, 2]``)
NEEDS = frozenset({POSTERIOR, GRADIENT, TAPS, IMAGES, ACTION})


@dataclass
class Forward:
    """One forward pass of the policy's encoder and bottleneck over ``N`` frames.

    Attributes:
        x: images ``[N, 3 cams, 3, H, W]`` in [0, 1].
        fm: the last conv feature map ``[N, 3, C, h, w]`` (requires_grad when the detector asked for `GRADIENT`).
        mu, logvar: the posterior ``[N, K]`` (part of the autograd graph when `GRADIENT` was asked for).
        taps: every block pooled to the detector's grid ``[N·3, ΣC, h, w]``, when asked for.
        extra: whatever a detector's own fused `encode` computed beside (read only by that detector).
    """

    x: torch.Tensor
    fm: torch.Tensor
    mu: torch.Tensor
    logvar: torch.Tensor
    taps: torch.Tensor | None = None
    extra: dict = field(default_factory=dict)

    def split(self, n: int) -> list["Forward"]:
        """A forward over ``n`` runs' frames → one `Forward` per run: the posterior and feature maps by row, the
        taps and each extra array by their equal share of rows (a run's cameras)."""

        def part(a, i: int):
            if not isinstance(a, (torch.Tensor, np.ndarray)) or a.ndim == 0 or a.shape[0] % n:
                return a
            k = a.shape[0] // n
            return a[i * k : (i + 1) * k]

        return [Forward(part(self.x, i), part(self.fm, i), part(self.mu, i), part(self.logvar, i),
                        part(self.taps, i) if self.taps is not None else None,
                        {key: part(v, i) for key, v in self.extra.items()}) for i in range(n)]


@dataclass
class Evaluation:
    """A detector's reading of one frame.

    Attributes:
        score: what the band bounds.
        heatmap: ``[H, 3W]`` where the score comes from, the three cameras side by side.
        bin_masses: ``[3]`` the heatmap's mean in each bin (`bins.bin_masses`, or the same from cells).
        onset_input: what an onset channel with ``source: patch`` reads (the appearance part of a fused score);
            None when that is the score itself.
        kl: the KL of the posterior when the detector computed it already (else the policy computes it).
    """

    score: float
    heatmap: np.ndarray
    bin_masses: np.ndarray
    onset_input: float | None = None
    kl: float | None = None


DETECTORS: dict[str, type["Detector"]] = {}


def register(cls: type["Detector"]) -> type["Detector"]:
    """Class decorator: make a detector kind loadable by its ``kind`` name."""
    if not set(cls.needs) <= NEEDS:
        raise ValueError(f"detector {cls.kind!r} needs unknown inputs {sorted(set(cls.needs) - NEEDS)}")
    DETECTORS[cls.kind] = cls
    for alias in cls.aliases:
        DETECTORS[alias] = cls
    return cls


class Detector(ABC):
    """One OOD detector. Subclasses set ``kind``, ``help``, ``needs`` and ``bins_measure``, implement `evaluate`,
    `batch_scores`, `to_dict` and `from_dict`, and, to be calibrated, `from_calibration`."""

    kind: ClassVar[str]
    help: ClassVar[str] = ""  # one line for `infer-bt detectors` and --help
    aliases: ClassVar[tuple[str, ...]] = ()  # older band.json names of the same kind (the first: its report keys)
    needs: ClassVar[frozenset[str]] = frozenset({POSTERIOR})
    bins_measure: str = "share"  # how `HeatmapBins` scores this detector's heatmaps (share / level / otsu)
    grid: tuple[int, int] | None = None  # the cell grid the taps are pooled to (None: the feature map's)
    rank: ClassVar[int] = 100  # where tables and band.json list it (this project's and the paper's first)
    two_sided: ClassVar[bool] = False  # its band is two-sided at the calibration's ``vib_kl_sides`` (a KL score)
    goal_policies: ClassVar[bool] = False  # fitted for a goal-conditioned policy too
    change_channel: ClassVar[bool] = True  # gets the change channel (the paper's chain is kept as published)
    trained: ClassVar[bool] = False  # its net is trained before calibration (`infer-bt train-baseline`)
    fit_reads_taps: ClassVar[bool] = False  # fitting reads the shared pass's tapped-feature sums
    onset_sources: ClassVar[tuple[str, ...]] = ("score",)  # what its onset channel may read (``patch``: a part)
    reads_kl: ClassVar[bool] = False  # its score is the posterior's KL (not fitted for a module without one)

    def deployed_rule(self):
        """A fixed alarm in place of the fitted one: (`KalmanSmoother`, `RiseRule`, `HeatmapBins`), or None (the
        default: the conformal band, onset and change channels and bins are fitted). With one, calibration fits a
        band on the rule's statistic only for the offline protocol (`ood.authors`)."""
        return None

    @classmethod
    def from_calibration(cls, calib) -> "Detector | None":
        """This kind fitted from the shared calibration pass; None when the calibration lacks what it needs (a
        proximity net, a trained baseline), or for a kind that is only ever loaded from a band.json entry."""
        return None

    def calibration_scores(self, calib) -> list[np.ndarray]:
        """The score of every frame of every calibration episode (default: from the images, batched)."""
        return calib.episode_scores(self, f"scores {self.kind}")

    def calibration_smoothing(self, config) -> float | None:
        """The ratio q/r of a Kalman smoother on this detector's score, from the calibration's settings (None)."""
        return None

    def _features(self, model: VIBPolicy, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The encoder's last feature map ``[N, 3, C, h, w]`` and, when asked for, the pooled taps."""
        with torch.no_grad():
            if TAPS not in self.needs:
                return model.encoder(x), None
            return encoder_taps(model, x, self.grid or model.fm_shape[1:])

    def encode(self, model: VIBPolicy, x: torch.Tensor) -> Forward:
        """The policy's forward pass over ``x [N, 3, 3, H, W]`` with what this detector reads (the posterior frame
        by frame, `posterior_of_each`: a step's numbers whatever the batch)."""
        fm, taps = self._features(model, x)
        if GRADIENT in self.needs:
            fm.requires_grad_(True)  # the retained feature map: the score's gradient stops here
            with torch.enable_grad():
                mu, logvar = posterior_of_each(model, fm)
        else:
            with torch.no_grad():
                mu, logvar = posterior_of_each(model, fm)
        return Forward(x, fm, mu, logvar, taps)

    @abstractmethod
    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        """One frame's score, heatmap and bin masses from its forward pass (``N = 1``)."""

    def evaluate_many(self, fwd: Forward, model: VIBPolicy, n: int) -> list[Evaluation]:
        """`evaluate` for a forward over ``n`` runs' frames (one frame each, a lockstep batch's step): one
        `Evaluation` per run, in order. The default evaluates each run's part (`Forward.split`); a detector may
        batch its own work instead, as long as each frame's reading is the one `evaluate` gives."""
        return [self.evaluate(f, model) for f in fwd.split(n)]

    @abstractmethod
    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        """The score of every frame of a batched forward pass ``[N]`` (calibration and reports: no heatmaps)."""

    def scores(self, model: VIBPolicy, images: np.ndarray, batch: int = 256) -> np.ndarray:
        """The score of every frame of ``images`` uint8 ``[T, 3, H, W, 3]``, in batches, without gradients."""
        out = []
        for i in range(0, len(images), batch):
            with torch.no_grad():
                fwd = self.encode_batch(model, to_input(images[i : i + batch]))
                out.append(np.asarray(self.batch_scores(fwd, model), np.float32))
        return np.concatenate(out) if out else np.zeros(0, np.float32)

    def encode_batch(self, model: VIBPolicy, x: torch.Tensor) -> Forward:
        """`encode` for scoring batches: the plain pass, never with a gradient."""
        fm, taps = self._features(model, x)
        with torch.no_grad():
            mu, logvar = model.bottleneck(fm)
        return Forward(x, fm, mu, logvar, taps)

    @abstractmethod
    def to_dict(self, folder: Path | None = None) -> dict:
        """band.json's entry for this detector; its arrays are written into ``folder`` when it has any."""

    @classmethod
    @abstractmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "Detector":
        """Inverse of `to_dict` (arrays read from ``folder``)."""


def load_detector(d: dict | None, folder: str | Path | None) -> Detector:
    """The detector a band.json entry describes (none: the paper's KL, as band.json files without one meant)."""
    d = d or {"kind": "vib_kl"}
    kind = d.get("kind")
    if kind not in DETECTORS:
        raise ValueError(f"unknown detector kind {kind!r} (known: {', '.join(sorted(DETECTORS))})")
    return DETECTORS[kind].from_dict(d, Path(folder) if folder is not None else None)


def posterior_of_each(model: VIBPolicy, fm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """μ, logvar of each frame of the feature maps ``fm [N, 3, C, h, w]``, one frame at a time. A step's forward
    (`Detector.encode`) uses it, so that the steps of a lockstep batch (`batched_step`) get the numbers each would
    get alone: a linear layer's matrix product over more rows may round differently (by about 3e-6 here). Batched
    scoring (`Detector.encode_batch`, calibration) keeps the one product."""
    if fm.shape[0] == 1:
        return model.bottleneck(fm)
    parts = [model.bottleneck(fm[i : i + 1]) for i in range(fm.shape[0])]
    return torch.cat([mu for mu, _ in parts]), torch.cat([logvar for _, logvar in parts])


def posterior_kl(fwd: Forward) -> np.ndarray:
    """KL[q(z|o) ‖ N(0, I)] per frame ``[N]`` (numpy: cheaper than torch on one frame's 64 numbers)."""
    return kl_divergence(fwd.mu.detach().numpy(), fwd.logvar.detach().numpy())
