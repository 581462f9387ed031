"""Calibrating a trained policy on nominal trajectories: the OOD score, the conformal band, the heatmap bins."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..data.episodes import iter_episodes, manifest_digest, read_manifest
from ..policy.model import VIBPolicy, to_input
from ..robot import Observation
from .band import FunctionalBand, chunk
from .bins import HeatmapBins, bin_masses
from .policy import OODAwarePolicy
from .score import OODScore


@torch.no_grad()
def posterior(model: VIBPolicy, images: np.ndarray, batch: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """μ and logvar for every frame ``images [T, 3, H, W, 3]`` (per frame: the bottleneck sees one frame)."""
    mus, lvs = [], []
    for i in range(0, len(images), batch):
        mu, lv = model.bottleneck(model.encoder(to_input(images[i : i + batch])))
        mus.append(mu.numpy())
        lvs.append(lv.numpy())
    return np.concatenate(mus), np.concatenate(lvs)


def false_alarm_rate(band: FunctionalBand, windows: np.ndarray) -> float:
    """Fraction of nominal windows in which any step is above the bound."""
    if len(windows) == 0:
        return float("nan")
    return float(np.mean((windows > band.bounds()[None, : windows.shape[1]]).any(1)))


def calibrate(
    model: VIBPolicy,
    data: str | Path,
    alpha: float = 0.05,
    T: int = 100,
    score: str = "mahalanobis",
    held_out: float = 0.3,
    seed: int = 0,
    heatmap_every: int = 3,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Fit the score, plain and modulated bands for both scores, and the bins; report each band on held-out episodes.

    The chosen band for a score is the plain one unless the modulated band has a lower held-out false-alarm rate
    without being looser on average. Everything is fitted on the same (seeded) 70 % of the episodes.
    """
    torch.set_num_threads(1)
    eps = list(iter_episodes(data))
    post = []
    for i, ep in enumerate(eps):
        post.append(posterior(model, ep.images))
        if on_progress:
            on_progress("posterior", i + 1, len(eps))
    order = np.random.default_rng(seed).permutation(len(eps))
    n_hold = int(round(len(eps) * held_out))
    fit_idx, hold_idx = order[n_hold:], order[:n_hold]
    scores = {"kl": OODScore("kl"), "mahalanobis": OODScore.fit_mahalanobis(np.concatenate([post[i][0] for i in fit_idx]))}
    report: dict = {"alpha": alpha, "T": T, "score": score}
    bands_out: dict = {}
    chosen_band: dict = {}
    for name, sc in scores.items():
        series = [sc(torch.from_numpy(m), torch.from_numpy(v)).numpy() for m, v in post]
        fit_w = chunk([series[i] for i in fit_idx], T)
        hold_w = chunk([series[i] for i in hold_idx], T)
        report["n_fit_windows"], report["n_heldout_windows"] = len(fit_w), len(hold_w)
        fitted = {}
        for kind in ("plain", "modulated"):
            band = FunctionalBand.fit(fit_w, alpha, modulated=(kind == "modulated"), rng=np.random.default_rng(seed))
            fitted[kind] = band
            report[f"{name}_{kind}_false_alarm_rate"] = false_alarm_rate(band, hold_w)
            report[f"{name}_{kind}_mean_bound"] = float(band.bounds().mean())
        pick = "modulated" if (report[f"{name}_modulated_false_alarm_rate"] < report[f"{name}_plain_false_alarm_rate"]
                               and report[f"{name}_modulated_mean_bound"] <= report[f"{name}_plain_mean_bound"]) else "plain"
        report[f"{name}_chosen"] = pick
        bands_out[name] = {k: b.to_dict() for k, b in fitted.items()}
        chosen_band[name] = fitted[pick]
        all_s = np.concatenate(series)
        report[f"{name}_nominal"] = {"mean": float(all_s.mean()), "p95": float(np.quantile(all_s, 0.95))}
    # bins: heatmaps of the chosen score on nominal fit frames
    policy = OODAwarePolicy(model, chosen_band[score], HeatmapBins(), score=scores[score])
    masses = []
    for j, i in enumerate(fit_idx):
        for img in eps[i].images[::heatmap_every]:
            policy.reset()
            masses.append(bin_masses(policy.step(Observation(images=img, pose=np.zeros(3), t=0.0)).heatmap))
        if on_progress:
            on_progress("heatmaps", j + 1, len(fit_idx))
    bins = HeatmapBins.fit(np.array(masses))
    return {
        "score": scores[score].to_dict(),
        "band": chosen_band[score].to_dict(),
        "bands": bands_out,
        "bins": bins.to_dict(),
        "report": report,
        "data": {"path": str(data), "digest": manifest_digest(read_manifest(data))},
    }
