"""`OODAwarePolicy`: one forward per tick gives the action, the KL, the score and its heatmap.

For posterior scores (KL, Mahalanobis of μ) the heatmap is Grad-CAM (one autograd.grad on the retained feature
map); for the patch score it is the per-cell distance map of the same forward pass, so no backward is run.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from ..policy.model import VIBPolicy, kl_divergence, to_input
from ..policy.train import load_checkpoint
from ..robot import Observation
from .band import FunctionalBand
from .bins import HeatmapBins, bin_masses
from .gradcam import fused_gradcam
from .model_folder import policy_folder
from .onset import OnsetScore
from .patch import bin_weights, tapped_features, upsample_cells
from .perception import Perception
from .proximity import SharedPass
from .score import OODScore


def one_blas_thread() -> None:
    """Limit numpy's BLAS to one thread for the whole process (idempotent).

    The step's numpy matmuls are tiny, and OpenBLAS's own thread pool spins against torch's for the same cores: a
    scenario run took 7.3 s with both pools on this 2-core machine, 3.7 s with one BLAS thread (the same track).
    """
    global _BLAS_LIMITED
    if not _BLAS_LIMITED:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")  # stays in force: the object is not used as a context manager
        _BLAS_LIMITED = True


_BLAS_LIMITED = False


class OODAwarePolicy:
    """A trained VIB policy wrapped with its conformal band and heatmap bins.

    Building one holds numpy's BLAS to one thread for the process (`one_blas_thread`).
    """

    def __init__(self, model: VIBPolicy, band: FunctionalBand, bins: HeatmapBins, name: str = "custom",
                 score: OODScore | None = None, onset: OnsetScore | None = None):
        self.model = model.eval()
        one_blas_thread()
        self.onset = onset
        self.band = band
        self.bins = bins
        self.score = score or OODScore("kl")
        self.name = name
        self.folder: Path | None = None  # where it was loaded from (None when built in memory)
        self.state: torch.Tensor | None = None
        self.t = 0
        self._shared: tuple | None = None  # (the ProximityScore it was built for, its SharedPass or None)
        self._weights: tuple | None = None  # (cell grid, its `bin_weights`)
        for p in self.model.parameters():
            p.requires_grad_(False)  # only the feature map needs a gradient

    @staticmethod
    def load(name_or_dir: str | Path = "default") -> "OODAwarePolicy":
        """Load ``default`` (shipped in package data) or a folder holding ``policy.pt`` and ``band.json``."""
        folder = policy_folder(name_or_dir)
        model, _ = load_checkpoint(folder / "policy.pt")
        cal = json.loads((folder / "band.json").read_text())
        policy = OODAwarePolicy(model, FunctionalBand.from_dict(cal["band"]), HeatmapBins.from_dict(cal["bins"]),
                                str(name_or_dir), OODScore.from_dict(cal.get("score"), folder),
                                OnsetScore.from_dict(cal.get("onset")))
        policy.folder = folder
        return policy

    def calibrated_scores(self) -> dict[str, OODScore]:
        """Every score calibrated with this model (from its band.json), the one in use included."""
        cal = json.loads((self.folder / "band.json").read_text()) if self.folder else {}
        found = {name: self.score if name == self.score.kind else OODScore.from_dict(d, self.folder)
                 for name, d in cal.get("scores", {}).items()}
        return found or {self.score.kind: self.score}

    def _shared_pass(self) -> SharedPass | None:
        """The encoder and the proximity net fused into one conv stack, for a proximity score (built once per score)."""
        prox = self.score.proximity
        if prox is None:
            return None
        if self._shared is None or self._shared[0] is not prox:
            fused = SharedPass(self.model.encoder.net, prox.net) if SharedPass.compatible(self.model.encoder.net, prox.net) else None
            self._shared = (prox, fused)
        return self._shared[1]

    def _bin_weights(self, cells_hw: tuple[int, int]) -> np.ndarray:
        if self._weights is None or self._weights[0] != cells_hw:
            self._weights = (cells_hw, bin_weights(cells_hw, self.model.cfg.image))
        return self._weights[1]

    def reset(self) -> None:
        """Reset the recurrent state, the band's time index and the onset channel's recent level (leg start, end of
        recovery)."""
        self.state = None
        self.t = 0
        if self.onset is not None:
            self.onset.reset()

    def step(self, obs: Observation) -> Perception:
        x = to_input(obs.images)[None]  # [1, 3, 3, H, W]
        patch_sv: float | None = None  # the patch part of a features score (what an onset channel may read)
        if self.score.from_features:
            # The torch calls run first and the distance map last: its precision matrices stream through the core's
            # L2, and whatever runs after them starts cold.
            with torch.no_grad():
                shared = self._shared_pass()
                if shared is not None:  # the proximity net's blocks run in the same conv calls as the encoder's
                    fm, taps, prox_features = shared.pooled(x[0], self.score.patch.grid)
                else:
                    fm, taps = tapped_features(self.model.encoder.net, x[0], self.score.patch.grid)
                mu, logvar = self.model.bottleneck(fm[None])
                act, self.state = self.model.decode(mu[:, None], self.state)
            kl = float(kl_divergence(mu.numpy()[0], logvar.numpy()[0]))
            patch = self.score.patch
            dmap = patch.distance_map(taps)
            weights = self._bin_weights((patch.grid[0], 3 * patch.grid[1]))  # the heatmap's bin means, from its cells
            if shared is not None:  # the proximity score: its tail in one compiled call
                sv, patch_sv, cells, bin_mass = self.score.proximity.frame(dmap[0], shared.estimate(prox_features),
                                                                          patch.top_k, patch.dim, weights)
            else:
                score, extra, patch_score = self.score.features_score(dmap, x)
                sv, patch_sv = float(score[0]), float(patch_score[0])
                cells = patch.cell_map(dmap[0], None if extra is None else extra[0])
                bin_mass = weights @ cells.ravel()
            heatmap = upsample_cells(cells, self.model.cfg.image)
        else:
            with torch.no_grad():
                fm = self.model.encoder(x)
            fm.requires_grad_(True)  # the retained feature map: the score's gradient stops here
            with torch.enable_grad():
                mu, logvar = self.model.bottleneck(fm)
                kl_t = kl_divergence(mu, logvar)[0]
                score = kl_t if self.score.kind == "kl" else self.score(mu, logvar)[0]
                heatmap = fused_gradcam(score, fm, self.model.cfg.image).numpy()
            sv, kl = float(score.detach()), float(kl_t.detach())
            bin_mass = bin_masses(heatmap)
            with torch.no_grad():
                act, self.state = self.model.decode(mu.detach()[:, None], self.state)
        a = act.numpy()[0, 0]
        v = float(a[0]) * self.model.cfg.v_scale
        w = float(a[1]) * self.model.cfg.omega_scale
        bound = self.band.bound(self.t)
        scores, bin_ood, side = self.bins.classify_masses(bin_mass)
        t = self.t
        self.t += 1
        onset_input = patch_sv if self.onset is not None and self.onset.source == "patch" and patch_sv is not None else sv
        onset = self.onset.update(onset_input) if self.onset is not None else None
        onset_bound = self.onset.bound(t) if self.onset is not None else None
        ood = sv > bound or (onset is not None and onset > onset_bound)
        return Perception((v, w), kl, sv, bound, bool(ood), heatmap, scores, bin_ood, side, t,
                          onset, onset_bound, self.onset.level if self.onset is not None else None,
                          onset_input if self.onset is not None else None)


_SHARED: dict[str, OODAwarePolicy] = {}


def shared_policy(name: str) -> OODAwarePolicy:
    """This process's one `OODAwarePolicy` for ``name`` (a shipped name or a model folder): loaded at the first call
    and the same object after that — what a worker process keeps for all its jobs. Every run resets it first, so
    runs in any order give the same results."""
    if name not in _SHARED:
        _SHARED[name] = OODAwarePolicy.load(name)
    return _SHARED[name]


@contextlib.contextmanager
def sharing(policies: dict[str, OODAwarePolicy]) -> Iterator[None]:
    """Within the block, `shared_policy` answers these already-loaded policies by name (a caller's own objects, for
    the jobs that run in this process); afterwards the process's cache is as it was."""
    saved = {k: _SHARED[k] for k in policies if k in _SHARED}
    _SHARED.update(policies)
    try:
        yield
    finally:
        for k in policies:
            _SHARED.pop(k, None)
        _SHARED.update(saved)
