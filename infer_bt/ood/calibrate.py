"""Calibrating a trained policy on nominal trajectories: the conformal band and the heatmap bins."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..data.episodes import iter_episodes, manifest_digest, read_manifest
from .band import FunctionalBand, chunk
from .bins import HeatmapBins, bin_masses
from .policy import OODAwarePolicy


def score_episode(policy: OODAwarePolicy, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """KL per frame and heatmap bin masses per frame, with the policy reset at the episode start."""
    from ..robot import Observation

    policy.reset()
    kls, masses = [], []
    for img in images:
        p = policy.step(Observation(images=img, pose=np.zeros(3), t=0.0))
        kls.append(p.kl)
        masses.append(bin_masses(p.heatmap))
    return np.array(kls), np.array(masses)


def false_alarm_rate(band: FunctionalBand, windows: np.ndarray) -> float:
    """Fraction of nominal windows in which any step is above the bound."""
    if len(windows) == 0:
        return float("nan")
    return float(np.mean((windows > band.bounds()[None, : windows.shape[1]]).any(1)))


def calibrate(
    policy: OODAwarePolicy,
    data: str | Path,
    alpha: float = 0.05,
    T: int = 100,
    held_out: float = 0.3,
    seed: int = 0,
    on_episode: Callable[[int, int], None] | None = None,
) -> dict:
    """Fit plain and modulated bands on nominal calibration episodes and report each on held-out episodes.

    Returns a dict with ``band`` (the chosen one: the plain band unless the modulated band has a lower held-out
    false-alarm rate while staying as tight on average), ``bands`` (both), ``bins`` and the figures.
    """
    torch.set_num_threads(1)
    series, masses = [], []
    eps = list(iter_episodes(data))
    for i, ep in enumerate(eps):
        kl, m = score_episode(policy, ep.images)
        series.append(kl)
        masses.append(m)
        if on_episode:
            on_episode(i, len(eps))
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(series))
    n_hold = int(round(len(series) * held_out))
    fit_idx, hold_idx = order[n_hold:], order[:n_hold]
    fit_windows = chunk([series[i] for i in fit_idx], T)
    hold_windows = chunk([series[i] for i in hold_idx], T)
    report: dict = {"alpha": alpha, "T": T, "n_fit_windows": len(fit_windows), "n_heldout_windows": len(hold_windows)}
    bands = {}
    for kind in ("plain", "modulated"):
        band = FunctionalBand.fit(fit_windows, alpha, modulated=(kind == "modulated"), rng=np.random.default_rng(seed))
        bands[kind] = band
        report[f"{kind}_false_alarm_rate"] = false_alarm_rate(band, hold_windows)
        report[f"{kind}_mean_bound"] = float(band.bounds().mean())
    p, m = report["plain_false_alarm_rate"], report["modulated_false_alarm_rate"]
    chosen = "modulated" if (m < p and report["modulated_mean_bound"] <= report["plain_mean_bound"]) else "plain"
    report["chosen"] = chosen
    report["nominal_kl"] = {"mean": float(np.concatenate(series).mean()), "p95": float(np.quantile(np.concatenate(series), 0.95))}
    bins = HeatmapBins.fit(np.concatenate([masses[i] for i in fit_idx]))
    manifest = read_manifest(data)
    return {
        "band": bands[chosen].to_dict(),
        "bands": {k: b.to_dict() for k, b in bands.items()},
        "bins": bins.to_dict(),
        "report": report,
        "data": {"path": str(data), "digest": manifest_digest(manifest)},
    }
