"""Cutting the heatmap into left / middle / right bins and deciding which are OOD.

Raw Grad-CAM mass is not comparable across bins (on nominal frames it favours the side cameras), so each bin's
share of the heatmap mass is scored against its own nominal distribution: ``score_b = share_b / q_b`` where
``q_b`` is the ``quantile`` of that bin's share on nominal calibration frames; a bin is OOD when its score
exceeds 1. A map that is empty, or flat (max and min bin mass within ``flat_tol`` of each other — a blacked-out
frame gives exactly 1/3 each), localises nothing: no bin is OOD and there is no side. With ``measure = "otsu"``
the masses are each bin's fraction of hot pixels after Otsu binarisation (`otsu_masses`), scored as shares.

The patch score's heatmap is a calibrated distance already (excess over a nominal cell's expected distance), so
its bins are scored by *level* instead: ``score_b = mass_b / q_b`` with ``q_b`` the ``quantile`` of bin b's mass
on nominal frames. A map hot in both side bins (a black frame) names no side either.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

BIN_NAMES = ("left", "middle", "right")


def side_of(bin_ood) -> str | None:
    """``left`` / ``right`` when exactly that side's bin is OOD (the middle may be too), else None."""
    left, _, right = (bool(b) for b in bin_ood)
    return "left" if left and not right else "right" if right and not left else None


def bin_masses(heatmap: np.ndarray) -> np.ndarray:
    """Mean heatmap value in each third of the columns (left, middle, right): the three cameras of a three-camera
    rig, the left, middle and right columns of a one-camera rig's image."""
    heatmap = np.asarray(heatmap)
    if heatmap.shape[1] % 3 == 0:  # three equal thirds (every rig here): one reduction, not three
        return heatmap.reshape(heatmap.shape[0], 3, -1).mean((0, 2), dtype=float)
    return np.array([b.mean() for b in np.array_split(np.asarray(heatmap, float), 3, axis=1)])


def otsu_masses(heatmap: np.ndarray, edges: tuple[float, float] | None = None) -> np.ndarray:
    """The heatmap binarised at its Otsu threshold (as the authors' deployment code does), then the fraction of
    each bin's pixels that are hot ``[3]``: the bins are the thirds of the columns, or the bands that ``edges`` (two
    fractions of the width) cut. An empty or constant map has no hot pixels."""
    h = np.asarray(heatmap, np.float32)
    top = float(h.max()) if h.size else 0.0
    if not np.isfinite(top) or top <= 0 or float(h.min()) == top:
        return np.zeros(3)
    u8 = np.clip(h / top * 255.0, 0, 255).astype(np.uint8)
    _, mask = cv2.threshold(u8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    if edges is None:
        return bin_masses(mask.astype(np.float32))
    cuts = [0, *(int(round(e * mask.shape[1])) for e in edges), mask.shape[1]]
    return np.array([mask[:, a:b].mean() if b > a else 0.0 for a, b in zip(cuts, cuts[1:])], float)


def upsample_cells(cells: np.ndarray, image_hw: tuple[int, int], cameras: int = 3) -> np.ndarray:
    """A cell map ``[h, cams·w]`` → ``[H, cams·W]`` by OpenCV's linear resize (torch's bilinear half-pixel
    sampling); ``image_hw`` is one camera's size."""
    return cv2.resize(cells, (cameras * image_hw[1], image_hw[0]), interpolation=cv2.INTER_LINEAR)


def bin_weights(cells_hw: tuple[int, int], image_hw: tuple[int, int], cameras: int = 3) -> np.ndarray:
    """``[3, h·cams·w]`` for cells ``cells_hw`` (all cameras side by side): each cell's share of each bin's mean in
    the upsampled map (`upsample_cells` is linear), so ``bin_weights @ cells.ravel()`` is `bin_masses` of the
    upsampled map without upsampling it."""
    n = cells_hw[0] * cells_hw[1]
    impulses = np.eye(n, dtype=np.float32).reshape(n, *cells_hw)
    return np.stack([bin_masses(upsample_cells(m, image_hw, cameras)) for m in impulses], 1)


@dataclass
class HeatmapBins:
    """Per-bin thresholds on the heatmap's mass share, calibrated on nominal frames."""

    thresholds: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    quantile: float = 0.95
    flat_tol: float = 0.05
    # "share" (Grad-CAM maps), "otsu" (Otsu-binarised Grad-CAM maps), "level" (distance maps) or "count" (the
    # authors' rule: each band's hot pixels against its own count, scored by level, never flat)
    measure: str = "share"

    def classify(self, heatmap: np.ndarray) -> tuple[np.ndarray, np.ndarray, str | None]:
        """(scores [3], ood [3], side): side is ``left``/``right`` only when exactly that side stands out."""
        return self.classify_masses(bin_masses(heatmap))

    def classify_masses(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, str | None]:
        """`classify` from the bins' masses ``[3]`` (`bin_masses` of the heatmap)."""
        total = m.sum()
        if not np.isfinite(total) or total <= 1e-12:
            return np.zeros(3), np.zeros(3, bool), None
        if self.measure in ("level", "count"):
            scores = m / self.thresholds
            ood = scores > 1.0
            return scores, ood, side_of(ood)
        if (m.max() - m.min()) <= self.flat_tol * m.max():
            return np.zeros(3), np.zeros(3, bool), None
        scores = (m / total) / self.thresholds
        ood = scores > 1.0
        return scores, ood, side_of(ood)

    @staticmethod
    def fit(nominal_masses: np.ndarray, quantile: float = 0.95, flat_tol: float = 0.05,
            measure: str = "share") -> "HeatmapBins":
        if measure not in ("share", "otsu", "level"):  # "count" bins are fixed by their rule, never fitted
            raise ValueError(f"HeatmapBins: measure must be share, otsu or level, not {measure!r}")
        m = np.asarray(nominal_masses, float)
        if measure == "level":  # floored so a bin that is always cold on nominal frames still has a finite scale
            return HeatmapBins(np.maximum(np.quantile(m, quantile, axis=0), 1e-6), quantile, flat_tol, "level")
        total = m.sum(1)
        share = m[total > 1e-12] / total[total > 1e-12, None]
        return HeatmapBins(np.quantile(share, quantile, axis=0), quantile, flat_tol, measure)

    def to_dict(self) -> dict:
        return {"thresholds": self.thresholds.tolist(), "quantile": self.quantile, "flat_tol": self.flat_tol,
                "measure": self.measure}

    @staticmethod
    def from_dict(d: dict) -> "HeatmapBins":
        return HeatmapBins(np.array(d["thresholds"]), d["quantile"], d["flat_tol"], d.get("measure", "share"))


def beside_only(bins) -> bool:
    """Exactly one side bin OOD and the middle clear: the trouble is beside the robot, not ahead of it."""
    left, middle, right = (bool(x) for x in bins)
    return not middle and left != right
