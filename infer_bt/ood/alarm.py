"""`Alarm`: what turns a detector's scores into OOD flags — the same object for every detector.

It holds the functional conformal band (`FunctionalBand`, one- or two-sided), the onset channel (`OnsetScore`,
optional), the change channel (`ChangeChannel`, optional: it reads the camera images, not the score) and an optional
Kalman smoother of the score (`KalmanSmoother`, the authors' deployment code smooths the KL). Per tick: the score is
smoothed (when a smoother is set), compared with the band at the time index, the onset channel reads its input, the
change channel the images, and the tick is OOD when any of them is outside its bound (the change channel: or
holds an alarm). Calibration fits the band on the same smoothed series, window by window from a reset, so
deployment and calibration see the same numbers.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .band import FunctionalBand
from .change import ChangeChannel, ChangeReading
from .onset import OnsetScore


@dataclass
class KalmanSmoother:
    """A scalar random-walk Kalman filter: the score is a level that drifts with variance ``q`` per tick, measured
    with noise of variance ``r``. The first tick after a reset passes through unchanged; from the next the filter
    runs at its steady-state gain.

    Attributes:
        q, r: process and measurement variance (score units²). Only their ratio shapes the output: the steady-state
            gain is near 1 for q ≫ r (no smoothing) and small for q ≪ r (heavy smoothing).
        p0: the variance the first tick starts at (None: the steady state's). The authors' deployment starts at 1,
            its filter (``filterpy``) then predicts and updates from the second tick, as here.
    """

    q: float
    r: float
    p0: float | None = None
    _x: float | None = field(init=False, default=None)
    _p: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        if not (self.q > 0 and self.r > 0 and math.isfinite(self.q) and math.isfinite(self.r)):
            raise ValueError("KalmanSmoother: q and r must be positive, finite numbers")

    def reset(self) -> None:
        self._x, self._p = None, 0.0

    def update(self, s: float) -> float:
        if self._x is None:  # start at the steady state's posterior variance: the gain is the same from tick 2 on
            prior = (self.q + math.sqrt(self.q * self.q + 4 * self.q * self.r)) / 2
            self._x, self._p = float(s), prior - self.q if self.p0 is None else float(self.p0)
            return self._x
        p = self._p + self.q
        k = p / (p + self.r)
        self._x += k * (float(s) - self._x)
        self._p = (1 - k) * p
        return self._x

    def series(self, scores: np.ndarray) -> np.ndarray:
        """One series from a reset (calibration: one call per window)."""
        f = KalmanSmoother(self.q, self.r, self.p0)
        return np.array([f.update(float(s)) for s in np.asarray(scores, float)])

    @staticmethod
    def fit(nominal: list[np.ndarray], ratio: float) -> "KalmanSmoother":
        """``r`` from the tick-to-tick noise of nominal series (half the variance of their first differences), and
        ``q = ratio · r``."""
        diffs = np.concatenate([np.diff(np.asarray(s, float)) for s in nominal if len(s) > 1])
        r = max(float(np.var(diffs)) / 2, 1e-9)
        return KalmanSmoother(ratio * r, r)

    def to_dict(self) -> dict:
        return {"q": self.q, "r": self.r, **({"p0": self.p0} if self.p0 is not None else {})}

    @staticmethod
    def from_dict(d: dict | None) -> "KalmanSmoother | None":
        if not d:
            return None
        return KalmanSmoother(float(d["q"]), float(d["r"]), float(d["p0"]) if d.get("p0") is not None else None)


@dataclass
class RiseRule:
    """The authors' deployed detection: an anomaly when the (smoothed) score has risen by more than ``threshold``
    over the last ``window`` ticks (the newest less the oldest of a full window); nothing until the window is full.
    It also keeps the raw scores of the window: a recovery is over when the score falls below the mean of the
    window's first ``base_ticks`` (`base`).

    Attributes:
        window, threshold, base_ticks: the authors' 40 ticks, 10 (in KL units) and 10 ticks.
    """

    window: int = 40
    threshold: float = 10.0
    base_ticks: int = 10
    _smoothed: deque = field(init=False, repr=False)
    _raw: deque = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not (2 <= self.window and 1 <= self.base_ticks <= self.window and math.isfinite(self.threshold)):
            raise ValueError("RiseRule: window at least 2, base_ticks from 1 to the window, a finite threshold")
        self.reset()

    def reset(self) -> None:
        self._smoothed = deque(maxlen=self.window)
        self._raw = deque(maxlen=self.window)

    def update(self, raw: float, smoothed: float) -> tuple[float, float | None]:
        """(the rise over the window, 0 until it is full; the mean of the window's first raw scores)."""
        self._raw.append(float(raw))
        self._smoothed.append(float(smoothed))
        base = float(np.mean(list(self._raw)[: self.base_ticks])) if len(self._raw) >= self.base_ticks else None
        full = len(self._smoothed) == self.window
        return (self._smoothed[-1] - self._smoothed[0] if full else 0.0), base

    def to_dict(self) -> dict:
        return {"window": self.window, "threshold": self.threshold, "base_ticks": self.base_ticks}

    @staticmethod
    def from_dict(d: dict | None) -> "RiseRule | None":
        return RiseRule(int(d["window"]), float(d["threshold"]), int(d["base_ticks"])) if d else None


@dataclass(frozen=True)
class AlarmReading:
    """One tick's verdict: the (smoothed) score against the band, the onset channel and the change channel (None
    without one)."""

    score: float
    bound: float
    lower: float
    ood: bool
    onset: float | None
    onset_bound: float | None
    onset_level: float | None
    onset_input: float | None
    change: ChangeReading | None = None
    base: float | None = None  # with a rise rule: the mean of its window's first raw scores (`RiseRule`)


@dataclass
class Alarm:
    """Band + onset channel (+ change channel, + smoother): scores (and images) in, OOD flags out. With a ``rise``
    rule (the authors' deployment) the rule decides in the band's place: the reading's score is the smoothed score's
    rise over the rule's window and its bound the rule's threshold."""

    band: FunctionalBand
    onset: OnsetScore | None = None
    smoother: KalmanSmoother | None = None
    change: ChangeChannel | None = None
    rise: RiseRule | None = None

    def reset(self) -> None:
        """Leg start, end of recovery: the onset channel forgets its level, the change channel its previous frame,
        the smoother its state."""
        if self.onset is not None:
            self.onset.reset()
        if self.change is not None:
            self.change.reset()
        if self.smoother is not None:
            self.smoother.reset()
        if self.rise is not None:
            self.rise.reset()

    def update(self, t: int, score: float, onset_input: float | None = None, images=None,
               yaw: float | None = None) -> AlarmReading:
        """Tick ``t`` (steps since the reset): ``score`` is the detector's; ``onset_input`` what the onset channel
        reads when that is not the score (the proximity detector's appearance part); ``images`` (``[3, H, W, 3]``)
        and the robot's ``yaw`` what the change channel reads (without images it is not run)."""
        s = self.smoother.update(score) if self.smoother is not None else score
        bound, lower = self.band.bound(t), self.band.lower(t)
        base = None
        if self.rise is not None:  # the authors' rule in the band's place
            s, base = self.rise.update(score, s)
            bound, lower = self.rise.threshold, -math.inf
        onset = level = onset_bound = None
        used = None
        if self.onset is not None:
            used = onset_input if self.onset.source == "patch" and onset_input is not None else s
            onset = self.onset.update(used)
            onset_bound = self.onset.bound(t)
            level = self.onset.level
        change = self.change.update(t, images, yaw) if self.change is not None and images is not None else None
        ood = s > bound or s < lower or (onset is not None and onset > onset_bound) or (change is not None and change.held)
        return AlarmReading(float(s), bound, lower, bool(ood), onset, onset_bound, level, used, change, base)

    def to_dict(self) -> dict:
        """band.json's ``band`` / ``onset`` / ``smoother`` / ``change`` (/ ``rise``) entries."""
        return {"band": self.band.to_dict(), "onset": self.onset.to_dict() if self.onset else None,
                "smoother": self.smoother.to_dict() if self.smoother else None,
                "change": self.change.to_dict() if self.change else None,
                **({"rise": self.rise.to_dict()} if self.rise else {})}

    @staticmethod
    def from_dict(d: dict) -> "Alarm":
        return Alarm(FunctionalBand.from_dict(d["band"]), OnsetScore.from_dict(d.get("onset")),
                     KalmanSmoother.from_dict(d.get("smoother")), ChangeChannel.from_dict(d.get("change")),
                     RiseRule.from_dict(d.get("rise")))
