"""Calibrating a trained policy on nominal trajectories: the OOD score, the conformal band, the heatmap bins."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..data.episodes import iter_episodes, manifest_digest, read_manifest
from ..policy.model import VIBPolicy, to_input
from ..robot import Observation
from ..specfile import write_atomic
from .band import FunctionalBand, chunk, sustained
from .bins import HeatmapBins, bin_masses
from .onset import OnsetScore
from .patch import PatchGaussian
from .policy import OODAwarePolicy
from .proximity import ProximityNet, ProximityScore
from .score import OODScore, frame_scores

PATCH_KEY = "_patch"  # the fitted PatchGaussian in calibrate()'s result: arrays, saved beside band.json


def false_alarm_rate(band: FunctionalBand, windows: np.ndarray) -> float:
    """Fraction of nominal windows with an alarm: ``band.run`` consecutive steps above the bound."""
    if len(windows) == 0:
        return float("nan")
    return float(np.mean(band.alarms(windows)))


def calibrate(
    model: VIBPolicy,
    data: str | Path,
    alpha: float = 0.05,
    T: int = 100,
    score: str = "patch",
    patch_top_k: int = 5,
    patch_dims: int | None = None,
    onset_alpha: float = 0.02,
    onset_history: int = 10,
    onset_source: str = "score",
    debounce: int = 1,
    held_out: float = 0.3,
    seed: int = 0,
    heatmap_every: int = 3,
    proximity: ProximityNet | None = None,
    on_progress: Callable[[str, int, int], None] | None = None,
) -> dict:
    """Fit the scores (KL, Mahalanobis of μ, patch), plain and modulated bands for each, and the bins of ``score``;
    report each band on held-out episodes. Write the result with `write_calibration`.

    The chosen band for a score is the plain one unless the modulated band has a lower held-out false-alarm rate
    without being looser on average. Everything is fitted on the same (seeded) 70 % of the episodes.

    ``onset_alpha`` > 0 also fits the onset channel (`OnsetScore`: the chosen score over the median of its last
    ``onset_history`` ticks) with a plain band at that level; the detector then flags when either channel is above
    its bound, so its nominal false-alarm rate is at most ``alpha + onset_alpha``. 0 leaves the onset channel out.

    With a ``proximity`` net the ``proximity`` score (the patch score plus the net's nearness excess,
    `ProximityScore`) is fitted and reported too; ``score="proximity"`` deploys it. ``onset_source="patch"`` takes
    the onset ratio of its patch part instead of the fused score.
    ``debounce`` fits both bands for a detector that waits for that many consecutive ticks above a bound
    (`FunctionalBand.run`; deploy with ``detection.n_consecutive`` at least that); the held-out rates count such
    sustained alarms.
    ``patch_dims`` keeps that many of the patch score's tapped channels (a seeded random subset, `PatchGaussian.fit`);
    None keeps all (fewer is faster and detects less: docs/results.md).
    """
    torch.set_num_threads(1)
    eps = list(iter_episodes(data))
    order = np.random.default_rng(seed).permutation(len(eps))
    n_hold = int(round(len(eps) * held_out))
    fit_idx, hold_idx = order[n_hold:], order[:n_hold]
    fit_set = set(fit_idx.tolist())
    acc = PatchGaussian.Accumulator()
    first = []
    for i, ep in enumerate(eps):
        first.append(frame_scores(model, {"kl": OODScore("kl")}, ep.images, accumulate=acc if i in fit_set else None))
        if on_progress:
            on_progress("features", i + 1, len(eps))
    maha = OODScore.fit_mahalanobis(np.concatenate([first[i]["mu"] for i in fit_idx]))
    patch = OODScore("patch", patch=PatchGaussian.fit(acc, model.fm_shape[1:], top_k=patch_top_k, dims=patch_dims,
                                                           seed=seed))
    scores = {"kl": OODScore("kl"), "mahalanobis": maha, "patch": patch}
    per_score: dict[str, list[np.ndarray]] = {"kl": [f["kl"] for f in first],
                                              "mahalanobis": [maha(torch.from_numpy(f["mu"]), None).numpy() for f in first],
                                              "patch": []}
    for i, ep in enumerate(eps):
        per_score["patch"].append(frame_scores(model, {"patch": patch}, ep.images)["patch"])
        if on_progress:
            on_progress("patch scores", i + 1, len(eps))
    if proximity is not None:
        estimates = []
        for i, ep in enumerate(eps):
            with torch.no_grad():
                estimates.append(np.concatenate([proximity.cells(to_input(ep.images[j : j + 256])).numpy()
                                                 for j in range(0, len(ep.images), 256)]))
            if on_progress:
                on_progress("proximity", i + 1, len(eps))
        prox = ProximityScore.fit(proximity, np.concatenate([estimates[i] for i in fit_idx]),
                                  np.concatenate([per_score["patch"][i] for i in fit_idx]))
        scores["proximity"] = OODScore("proximity", patch=patch.patch, proximity=prox)
        per_score["proximity"] = [prox.fuse(ps, prox.excess(prox.standardise(est))) for ps, est in zip(per_score["patch"], estimates)]
    if score not in scores:
        raise ValueError(f"score {score!r} needs {'a proximity net' if score == 'proximity' else 'a known kind'}")
    report: dict = {"alpha": alpha, "T": T, "score": score}
    bands_out: dict = {}
    chosen_band: dict = {}
    for name in scores:
        series = per_score[name]
        fit_w = chunk([series[i] for i in fit_idx], T)
        hold_w = chunk([series[i] for i in hold_idx], T)
        report["n_fit_windows"], report["n_heldout_windows"] = len(fit_w), len(hold_w)
        fitted = {}
        for kind in ("plain", "modulated"):
            band = FunctionalBand.fit(fit_w, alpha, modulated=(kind == "modulated"), rng=np.random.default_rng(seed),
                                      run=debounce)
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
    onset = None
    if onset_alpha > 0:
        source = onset_source if scores[score].from_features else "score"
        series = per_score["patch" if source == "patch" else score]
        floor = float(np.quantile(np.concatenate([series[i] for i in fit_idx]), 0.25))
        onset = OnsetScore(onset_history, max(floor, 1e-6), source=source)
        fit_w, hold_w = (chunk([series[i] for i in idx], T) for idx in (fit_idx, hold_idx))
        ratios = {name: np.array([onset.series(w) for w in wins]).reshape(len(wins), T)
                  for name, wins in (("fit", fit_w), ("hold", hold_w))}
        onset.band = FunctionalBand.fit(ratios["fit"], onset_alpha, rng=np.random.default_rng(seed), run=debounce)
        report["onset_alpha"] = onset_alpha
        report["onset_false_alarm_rate"] = false_alarm_rate(onset.band, ratios["hold"])
        scored = chunk([per_score[score][i] for i in hold_idx], T)
        either = (scored > chosen_band[score].bounds()[None]) | (ratios["hold"] > onset.band.bounds()[None])
        report["detector_false_alarm_rate"] = float(sustained(either, debounce).any(1).mean()) if len(hold_w) else float("nan")
    report["debounce"] = debounce
    # bins: heatmaps of the chosen score on nominal fit frames
    policy = OODAwarePolicy(model, chosen_band[score], HeatmapBins(), score=scores[score])
    masses = []
    for j, i in enumerate(fit_idx):
        for img in eps[i].images[::heatmap_every]:
            policy.reset()
            masses.append(bin_masses(policy.step(Observation(images=img, pose=np.zeros(3), t=0.0)).heatmap))
        if on_progress:
            on_progress("heatmaps", j + 1, len(fit_idx))
    # distance maps are scored by level against a high nominal quantile (0.99: strict side 0.87-0.90 on detected
    # side-pedestrian frames in the report vs 0.60-0.79 at 0.90-0.95); Grad-CAM maps by mass share
    bins = (HeatmapBins.fit(np.array(masses), quantile=0.99, measure="level") if scores[score].from_features
            else HeatmapBins.fit(np.array(masses)))
    return {
        "score": scores[score].to_dict(),
        "scores": {name: sc.to_dict() for name, sc in scores.items()},
        PATCH_KEY: patch.patch,
        "band": chosen_band[score].to_dict(),
        "bands": bands_out,
        "bins": bins.to_dict(),
        "onset": onset.to_dict() if onset else None,
        "report": report,
        "data": {"path": str(data), "digest": manifest_digest(read_manifest(data))},
    }


def write_calibration(folder: str | Path, result: dict) -> Path:
    """Write ``patch.npz`` then ``band.json`` into ``folder`` (each atomically; band.json last, so it never names
    arrays that are not there yet). Returns the band.json path."""
    folder = Path(folder)
    result = dict(result)
    patch = result.pop(PATCH_KEY, None)
    if patch is not None:
        patch.save(folder / result["scores"]["patch"]["file"])
    write_atomic(folder / "band.json", json.dumps(result, indent=1))
    return folder / "band.json"
