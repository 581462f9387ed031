"""The paper's detection / recognition protocol (its Fig. 3): the counting on scored trajectories, and the
ground-truth bins from the simulator's geometry.

These are the pieces the benchmark is built from; each is a plain function of arrays, checked on hand-built cases
(tests/test_paper_protocol.py).

**Detection.** A trajectory is a series of per-frame deviations from the band's mean function (``(s_t − μ_t) /
m_t``, the quantity the band's width bounds). At significance α the band's width is the conformal quantile of the
calibration windows' largest deviations (`widths`), and a frame is flagged when its deviation is above it. A failure
trajectory is detected at α when any frame from the failure on is flagged; a normal one is a false positive when any
frame is. Each α gives one (FPR, TPR) point; the ROC joins them between (0, 0) and (1, 1) and the AUC is the
trapezoid area.

**Recognition.** Failure trajectories only, at the α whose detections first reach a TPR of 0.9 (`alpha_at_tpr`), so
every detector is compared at the same sensitivity. Per frame from the failure on and per bin k, the score is
𝟙[frame flagged] · (heatmap mass in bin k), and the frame is a positive for bin k when the failure's object is seen
in that bin (`truth_bins`; every bin for a blackout). One ROC and AUC per bin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ood.band import conformal_width
from ..sim.render import CameraRig
from ..sim.world import PEDESTRIAN_RADIUS, Kind
from .ood_report import auroc, roc_curve

BINS = ("left", "middle", "right")


@dataclass
class ScoredTrajectory:
    """One test trajectory as a detector saw it.

    Attributes:
        deviation: ``[T]`` per-frame deviation above the band's mean function (flagged above the width).
        bin_mass: ``[T, 3]`` the heatmap's mass per bin (zeros for a detector without recognition).
        onset: the frame index the failure takes effect at (None: a normal trajectory).
        truth: ``[T, 3]`` bins that see the failure's object (only read from ``onset`` on).
        lower: ``[T]`` deviation below the mean function, for a two-sided band (flagged above its lower width).
        extra: ``[T]`` frames flagged by the alarm's other channels at their calibrated levels (onset, change),
            whatever α the band is traced at.
    """

    deviation: np.ndarray
    bin_mass: np.ndarray
    onset: int | None = None
    truth: np.ndarray | None = None
    lower: np.ndarray | None = None
    extra: np.ndarray | None = None


Width = float | tuple[float, float | None]  # the upper width, or (upper, lower) for a two-sided band


def widths(max_deviations: np.ndarray, alphas) -> dict[float, float]:
    """The band's width at each α: the conformal quantile of the calibration windows' largest deviations."""
    return {float(a): conformal_width(np.asarray(max_deviations, float), float(a)) for a in alphas}


def flags(traj: ScoredTrajectory, width: Width) -> np.ndarray:
    """``[T]`` frames flagged with the band at ``width``: above the upper width, below the lower one (two-sided),
    or flagged by the other channels."""
    up, low = width if isinstance(width, tuple) else (width, None)
    f = np.asarray(traj.deviation, float) > up
    if low is not None and traj.lower is not None:
        f |= np.asarray(traj.lower, float) > low
    if traj.extra is not None:
        f |= np.asarray(traj.extra, bool)
    return f


def _flagged(traj: ScoredTrajectory, width: Width) -> bool:
    f = flags(traj, width)
    return bool((f[traj.onset:] if traj.onset is not None else f).any())


def detection_points(trajectories: list[ScoredTrajectory], band_widths: dict[float, Width]) -> list[dict]:
    """One ROC point per α: ``{"alpha", "width", "fpr", "tpr"}``, in increasing α."""
    fail = [t for t in trajectories if t.onset is not None]
    normal = [t for t in trajectories if t.onset is None]
    if not fail or not normal:
        raise ValueError("detection needs failure and normal trajectories")
    points = []
    for a in sorted(band_widths):
        w = band_widths[a]
        points.append({"alpha": a, "width": list(w) if isinstance(w, tuple) else w, "tpr": float(np.mean([_flagged(t, w) for t in fail])),
                       "fpr": float(np.mean([_flagged(t, w) for t in normal]))})
    return points


def curve_auc(fpr, tpr) -> float:
    """Trapezoid area under an ROC given as points, joined between (0, 0) and (1, 1) in increasing FPR (TPR
    breaking ties)."""
    pts = sorted(set(zip(map(float, fpr), map(float, tpr))) | {(0.0, 0.0), (1.0, 1.0)})
    x, y = np.array(pts).T
    return float(np.sum(np.diff(x) * (y[1:] + y[:-1]) / 2))


def detection_auc(points: list[dict]) -> float:
    return curve_auc([p["fpr"] for p in points], [p["tpr"] for p in points])


def alpha_at_tpr(points: list[dict], target: float = 0.9) -> float:
    """The smallest α whose TPR reaches ``target`` (the least sensitive such band); the largest α when none does."""
    reached = [p["alpha"] for p in points if p["tpr"] >= target - 1e-12]
    return min(reached) if reached else max(p["alpha"] for p in points)


def recognition(trajectories: list[ScoredTrajectory], width: Width) -> dict[str, dict]:
    """Per bin: the ROC (``fpr``, ``tpr``) and ``auc`` of 𝟙[flagged] · bin mass over the failure trajectories'
    frames from their onset, against the ground-truth bins; ``auc`` is None for a bin that is never (or always) a
    positive."""
    scores, labels = [], []
    for t in trajectories:
        if t.onset is None:
            continue
        if t.truth is None:
            raise ValueError("a failure trajectory needs its ground-truth bins")
        flag = flags(t, width)[t.onset:].astype(float)[:, None]
        scores.append(flag * np.asarray(t.bin_mass, float)[t.onset:])
        labels.append(np.asarray(t.truth, bool)[t.onset:])
    if not scores:
        raise ValueError("recognition needs failure trajectories")
    s, y = np.concatenate(scores), np.concatenate(labels)
    out = {}
    for k, name in enumerate(BINS):
        pos, neg = s[y[:, k], k], s[~y[:, k], k]
        if len(pos) == 0 or len(neg) == 0:
            out[name] = {"auc": None, "fpr": [], "tpr": [], "positives": int(len(pos)), "negatives": int(len(neg))}
            continue
        fpr, tpr = roc_curve(neg, pos)
        out[name] = {"auc": auroc(neg, pos), "fpr": fpr.tolist(), "tpr": tpr.tolist(), "positives": int(len(pos)),
                     "negatives": int(len(neg))}
    return out


def truth_bins(pose, rig: CameraRig, objects: list[np.ndarray], blackout: bool = False,
               max_range_m: float = 8.0) -> tuple[bool, bool, bool]:
    """Which bins (left, middle, right: `CameraRig.bearing_bin`) see any of ``objects`` (each ``[N, 2]`` sample points on the
    failure's pedestrian, barrier or clutter) from ``pose`` (x, y, yaw), within ``max_range_m``; every bin for a
    blackout. Occlusion by other geometry is not modelled: the protocol's failures stand in front of the robot."""
    if blackout:
        return (True, True, True)
    x, y, yaw = (float(v) for v in pose[:3])
    seen = [False, False, False]
    for pts in objects:
        p = np.asarray(pts, float).reshape(-1, 2)
        d = p - (x, y)
        near = np.hypot(d[:, 0], d[:, 1]) <= max_range_m
        for dx, dy in d[near]:
            b = (np.arctan2(dy, dx) - yaw + np.pi) % (2 * np.pi) - np.pi
            cam = rig.bearing_bin(float(b))
            if cam is not None:
                seen[cam] = True
    return (seen[0], seen[1], seen[2])


def circle_points(centre, radius: float, n: int = 16) -> np.ndarray:
    """Sample points on a circle (a pedestrian's outline)."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.asarray(centre, float)[None] + radius * np.stack([np.cos(a), np.sin(a)], 1)


def segment_points(a, b, step_m: float = 0.05) -> np.ndarray:
    """Sample points along a wall segment (a barrier, a clutter box's side)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.hypot(*(b - a)) / step_m)) + 1)
    return a[None] + np.linspace(0, 1, n)[:, None] * (b - a)[None]


def failure_objects(world, crowd) -> list[np.ndarray]:
    """Sample points of what a failure put in the world: barrier and failure-clutter segments, and the close
    pedestrian (``kind == "close"``) while it is there."""
    objects = [segment_points(a, b) for a, b, k in zip(world.seg_a, world.seg_b, world.seg_kind)
               if int(k) in (Kind.BARRIER, Kind.FAILURE_CLUTTER)]
    objects += [circle_points(p.pos, PEDESTRIAN_RADIUS) for p in crowd.visible if p.kind == "close"]
    return objects
