"""The paper's authors' detector as they deployed it (``vib_kl_authors``), with their constants.

Their deployment code (GoAnywhereNUS/visualnav-transformer, branch ``gnm_vae``: ``GNM_VAE_Inference`` and
``cam_utils.show_cam_on_image``) does not use the paper's conformal band. Per tick:

- the VIB's KL is Kalman-filtered (``filterpy``, one state: R = 100, Q = 0.01, P₀ = 1, x₀ the first KL);
- an anomaly is flagged when the filtered KL has risen by more than 10 over the last 40 ticks (the newest less the
  oldest of a full window);
- the KL's Grad-CAM is binarised with Otsu and the hot pixels are counted in three column bands. Their image is 85
  columns wide and the bands are columns 0–28, 28–46 and 46–85. Here they are the same fractions of the cameras'
  width side by side;
- a recovery backtracks when every band has more than 1500 hot pixels (of 64 × 85). It otherwise rotates toward the
  band with the fewest (`recovery.authors`), and ends when the KL falls below the mean of the window's first 10 KLs.

These are `Alarm`'s `KalmanSmoother` (with ``p0``) and `RiseRule`, and `HeatmapBins` with the ``count`` measure,
which scores a band's hot-pixel fraction against the fraction that 1500 pixels are of that band. The same counts are
scored whatever the image size. With the authors' widths the middle band holds 64 × 18 = 1152 pixels, fewer than
1500, so their backtrack can never be chosen; that is reproduced, not corrected.

Calibration fits a band on the rise statistic as well (`deployed_rule`), so that the paper's offline protocol can
trace this detector's ROC across α like every other. The tree reads only the authors' fixed rule.
"""

from __future__ import annotations

import numpy as np

from .alarm import KalmanSmoother, RiseRule
from .bins import HeatmapBins
from .detector import register
from .posterior import VIBKLDetector

IMAGE_COLUMNS, IMAGE_ROWS = 85, 64  # the authors' Grad-CAM image
BAND_COLUMNS = (28, 46)  # their band edges, in its columns
SWITCH_PIXELS = 1500  # hot pixels in every band that choose a backtrack
KALMAN_R, KALMAN_Q, KALMAN_P0 = 100.0, 0.01, 1.0
RISE_WINDOW, RISE_THRESHOLD, BASE_TICKS = 40, 10.0, 10
EDGES = (BAND_COLUMNS[0] / IMAGE_COLUMNS, BAND_COLUMNS[1] / IMAGE_COLUMNS)


def band_thresholds() -> np.ndarray:
    """Each band's hot-pixel fraction that `SWITCH_PIXELS` is of it ``[3]`` (above 1 in the middle band)."""
    cols = np.diff([0, *BAND_COLUMNS, IMAGE_COLUMNS])
    return SWITCH_PIXELS / (IMAGE_ROWS * cols.astype(float))


def authors_bins() -> HeatmapBins:
    """The bins the authors' rule reads: a band is "over" when its hot pixels exceed `SWITCH_PIXELS`."""
    return HeatmapBins(band_thresholds(), quantile=1.0, flat_tol=0.0, measure="count")


def rise_series(smoothed: np.ndarray, window: int = RISE_WINDOW) -> np.ndarray:
    """The rise rule's statistic over a series from a reset: the newest less the oldest of the last ``window``
    values, 0 until the window is full (what `RiseRule.update` gives tick by tick)."""
    s = np.asarray(smoothed, float)
    out = np.zeros_like(s)
    if len(s) >= window:
        out[window - 1:] = s[window - 1:] - s[: len(s) - window + 1]
    return out


@register
class AuthorsKLDetector(VIBKLDetector):
    """The authors' deployed detector: the KL, filtered and tested for a rise; Otsu counts in their bands."""

    kind = "vib_kl_authors"
    help = "the paper's authors' deployment: the Kalman-filtered KL's rise over 40 ticks, Otsu counts in 3 bands"
    aliases = ()
    rank = 2
    two_sided = False
    goal_policies = False
    change_channel = False
    edges = EDGES  # their column bands, scaled to the image width

    @classmethod
    def from_calibration(cls, calib) -> "AuthorsKLDetector":
        return cls()

    def __init__(self):
        super().__init__("otsu")
        self.bins_measure = "count"

    def calibration_scores(self, calib) -> list[np.ndarray]:
        return calib.kls

    def calibration_smoothing(self, config) -> float | None:
        return None  # the authors' own filter, fixed (`deployed_rule`)

    def deployed_rule(self) -> tuple[KalmanSmoother, RiseRule, HeatmapBins]:
        """The filter, the rise rule and the bins, with the authors' constants (calibration fits nothing here)."""
        return (KalmanSmoother(KALMAN_Q, KALMAN_R, KALMAN_P0), RiseRule(RISE_WINDOW, RISE_THRESHOLD, BASE_TICKS),
                authors_bins())

    def to_dict(self, folder=None) -> dict:
        return {"kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict, folder) -> "AuthorsKLDetector":
        return cls()
