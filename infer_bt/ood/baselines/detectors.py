"""The paper's external baselines (its Table I) as detectors on the common interface.

They read the camera images only (`IMAGES`; RND also the policy's action), never the policy's features: that is
what makes them external to the policy, the contrast the paper's H1 draws. Each scores one frame:

* ``flow`` — negative log-likelihood of a PCA embedding under a normalising flow. No recognition.
* ``rnd`` — random network distillation error on images + action. No recognition.
* ``ae`` — the autoencoder's reconstruction MSE; recognition from the pixel-wise errors per bin.
* ``vae_r`` — the VAE's reconstruction MSE (decoded from μ); recognition from its pixel-wise errors.
* ``vae_kl`` — the same VAE's KL (summed over the cameras); recognition by Grad-CAM of the KL on the encoder's last
  conv block, fused across the cameras like the paper's detector.

A detector without recognition returns an all-zero heatmap, so no bin is ever OOD and the informed tree, which
then has no side, backtracks, as the blind tree would.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from ...policy.model import VIBPolicy, kl_divergence, to_input
from ..bins import bin_masses, upsample_cells
from ..detector import ACTION, IMAGES, POSTERIOR, Detector, Evaluation, Forward, register
from ..gradcam import fused_gradcam
from .checkpoint import file_name, load_net


def pool_cameras(x: torch.Tensor, d: int) -> torch.Tensor:
    """``[N, 3, 3, H, W]`` camera images → each average-pooled by ``d`` ``[N, 3, 3, H/d, W/d]`` (what the baselines
    read, in training and at deployment)."""
    if d == 1:
        return x
    y = F.avg_pool2d(x.flatten(0, 1), d)
    return y.view(*x.shape[:2], *y.shape[1:])


class BaselineDetector(Detector):
    """A baseline over the pooled camera images; subclasses define `frame_scores` and, with recognition,
    `evaluate`."""

    needs: ClassVar[frozenset[str]] = frozenset({POSTERIOR, IMAGES})
    bins_measure = "level"  # error maps are levels; an all-zero map (no recognition) names no bin
    net_name: ClassVar[str]
    trained = True  # `infer-bt train-baseline` trains its net first
    change_channel = False  # the paper's baselines, as published

    @classmethod
    def from_calibration(cls, calib) -> "BaselineDetector | None":
        """The baseline trained into the model folder (`load_baselines`), if there is one."""
        return calib.trained.get(cls.kind)

    def __init__(self, net: torch.nn.Module, file: str | None = None):
        self.net = net
        self.cfg = net.cfg
        self.file = file or file_name(self.net_name)

    def small(self, x: torch.Tensor) -> torch.Tensor:
        """``[N, 3, 3, H, W]`` → the pooled cameras ``[N, 3, 3, h, w]``."""
        return pool_cameras(x, self.cfg.downsample)

    def frame_scores(self, xs: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        """The score of each frame of the pooled cameras ``xs [N, 3, 3, h, w]`` ``[N]``."""
        raise NotImplementedError

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:  # no recognition
        with torch.no_grad():
            score = float(self.frame_scores(self.small(fwd.x), fwd.extra.get("action"))[0])
        h, w = model.cfg.image
        return Evaluation(score, np.zeros((h, model.cfg.cameras * w), np.float32), np.zeros(3))

    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        with torch.no_grad():
            return self.frame_scores(self.small(fwd.x), fwd.extra.get("action")).numpy()

    def scores(self, model: VIBPolicy, images: np.ndarray, batch: int = 256) -> np.ndarray:
        """Every frame's score straight from the images (the policy's encoder is not needed)."""
        out = []
        with torch.no_grad():
            for i in range(0, len(images), batch):
                out.append(self.frame_scores(self.small(to_input(images[i : i + batch])), None).numpy())
        return np.concatenate(out).astype(np.float32) if out else np.zeros(0, np.float32)

    def to_dict(self, folder: Path | None = None) -> dict:
        return {"kind": self.kind, "file": self.file}

    @classmethod
    def from_dict(cls, d: dict, folder: Path | None) -> "BaselineDetector":
        if folder is None:
            raise ValueError(f"loading the {d['kind']} baseline needs the folder holding {d['file']}")
        return cls(load_net(Path(folder) / d["file"]), d["file"])


@register
class FlowDetector(BaselineDetector):
    kind = "flow"
    help = "the paper's baseline: a normalising flow's NLL of a PCA embedding (no recognition)"
    net_name = "flow"
    rank = 10

    def frame_scores(self, xs, action):
        return self.net(xs)


@register
class RNDDetector(BaselineDetector):
    """RND on images + the policy's normalised action: the step's own (`ACTION`); over a recorded episode the
    policy is run along it from a reset (`scores`), as a run would."""

    kind = "rnd"
    help = "the paper's baseline: random network distillation on images and action (no recognition)"
    net_name = "rnd"
    rank = 11
    needs = frozenset({POSTERIOR, IMAGES, ACTION})

    def frame_scores(self, xs, action):
        if action is None:
            raise ValueError("the rnd baseline scores an action beside the images")
        return self.net(xs, action)

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        if "action" not in fwd.extra:  # outside the step (bins fitting): the action of this frame alone
            with torch.no_grad():
                fwd.extra["action"] = model.decode(fwd.mu.detach()[:, None], None)[0][:, 0]
        return super().evaluate(fwd, model)

    def batch_scores(self, fwd: Forward, model: VIBPolicy) -> np.ndarray:
        if "action" not in fwd.extra:
            with torch.no_grad():
                fwd.extra["action"] = model.decode(fwd.mu.detach()[None], None)[0][0]  # the batch as one sequence
        return super().batch_scores(fwd, model)

    def scores(self, model: VIBPolicy, images: np.ndarray, batch: int = 256) -> np.ndarray:
        out, state = [], None
        with torch.no_grad():
            for i in range(0, len(images), batch):
                x = to_input(images[i : i + batch])
                act, _, _, state = model(x[None], state)
                out.append(self.frame_scores(self.small(x), act[0]).numpy())
        return np.concatenate(out).astype(np.float32) if out else np.zeros(0, np.float32)


class _ReconstructionDetector(BaselineDetector):
    """The reconstruction MSE of the pooled cameras; the heatmap is each pixel's squared error (summed over colour),
    the cameras side by side, upsampled to the policy's image."""

    def errors(self, xs: torch.Tensor) -> torch.Tensor:
        """Squared error per pixel ``[N, 3 cams, 3, h, w]``."""
        recon = self.net(xs.flatten(0, 1))[0]
        return (recon.view(xs.shape) - xs).pow(2)

    def frame_scores(self, xs, action):
        return self.errors(xs).flatten(1).mean(1)

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        with torch.no_grad():
            err = self.errors(self.small(fwd.x))[0]  # [3, 3, h, w]
        pix = err.sum(1).numpy()  # [cams, h, w]
        cells = np.ascontiguousarray(pix.transpose(1, 0, 2).reshape(pix.shape[1], -1))  # [h, 3w]
        heat = upsample_cells(cells, model.cfg.image, model.cfg.cameras)
        return Evaluation(float(err.mean()), heat, bin_masses(heat))


@register
class AEDetector(_ReconstructionDetector):
    kind = "ae"
    help = "the paper's baseline: an autoencoder's reconstruction error"
    net_name = "ae"
    rank = 12


@register
class VAEReconstructionDetector(_ReconstructionDetector):
    kind = "vae_r"
    help = "the paper's baseline: a VAE's reconstruction error"
    net_name = "vae"
    rank = 13


@register
class VAEKLDetector(BaselineDetector):
    """The VAE's KL[q(z|o) ‖ N(0, I)] summed over the three cameras, Grad-CAM of it for the bins (share of mass,
    as the paper's detector)."""

    kind = "vae_kl"
    help = "the paper's baseline: the same VAE's KL, Grad-CAM of it for the bins"
    net_name = "vae"
    rank = 14
    two_sided = True
    bins_measure = "share"

    def frame_scores(self, xs, action):
        _, mu, logvar = self.net.encode(xs.flatten(0, 1))
        return kl_divergence(mu, logvar).view(len(xs), -1).sum(1)

    def evaluate(self, fwd: Forward, model: VIBPolicy) -> Evaluation:
        xs = self.small(fwd.x)
        with torch.no_grad():
            fm = self.net.encoder(xs.flatten(0, 1))
        fm = fm.view(1, xs.shape[1], *fm.shape[1:]).detach().requires_grad_(True)  # the Grad-CAM target
        with torch.enable_grad():
            mu, logvar = self.net.code_of(fm.flatten(0, 1))
            kl = kl_divergence(mu, logvar).sum()
            heat = fused_gradcam(kl, fm, model.cfg.image).numpy()
        return Evaluation(float(kl.detach()), heat, bin_masses(heat))


BASELINE_CLASSES: dict[str, type[BaselineDetector]] = {
    c.kind: c for c in (FlowDetector, RNDDetector, AEDetector, VAEReconstructionDetector, VAEKLDetector)}
BASELINES = tuple(BASELINE_CLASSES)  # the detectors they give, in the order tables list them


def load_baselines(folder: str | Path, names=None) -> dict[str, BaselineDetector]:
    """The baselines whose nets ``folder`` holds (`checkpoint.file_name`), by detector name; ``names`` limits them.
    vae_r and vae_kl share one net."""
    nets: dict[str, torch.nn.Module] = {}
    out: dict[str, BaselineDetector] = {}
    for name, cls in BASELINE_CLASSES.items():
        path = Path(folder) / file_name(cls.net_name)
        if (names is None or name in names) and path.is_file():
            if cls.net_name not in nets:
                nets[cls.net_name] = load_net(path)
            out[name] = cls(nets[cls.net_name])
    return out
