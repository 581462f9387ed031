"""`OnsetScore`: the detector's score over its own recent level — a second channel for sudden onsets.

Why beside the absolute band: the band's width is set by the worst nominal windows (corridors with boxes close to
one side camera), so it sits far above a quiet park's scores. A pedestrian stepping in close to a side camera in the
park lifts the score several-fold within one tick, yet often stays under that bound. Nominal scores change as the
scene does — gradually while driving past things — so the ratio of a score to the median of the previous ``history``
ticks rarely jumps. The ratio has its own functional conformal band, calibrated on the same nominal windows (each
restarting at a reset, as at deployment), at its own ``alpha``; the detector flags when either channel is above its
bound, so its nominal false-alarm rate is at most the sum of the two alphas (union bound; ``ood-report`` measures
it).

The median's floor keeps the ratio meaningful when the recent scores are near zero: a jump from 5 to 40 is not news.
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from .band import FunctionalBand


@dataclass
class OnsetScore:
    """``s_t / max(median(s_{t-history} … s_{t-1}), floor)``, 1.0 at the first tick after a reset.

    Attributes:
        history: how many past ticks the level is the median of (10 = 1 s at 10 Hz).
        floor: the lowest level a ratio is taken against (calibration sets it to the score's nominal 25th percentile).
        band: the conformal band on the ratio (None until calibrated: then it never flags).
        source: which score the ratio is taken of: ``score`` (the detector's own) or ``patch`` (its appearance part,
            when the detector is the proximity score: the proximity term's spikes would make every ratio jumpy).
    """

    history: int = 10
    floor: float = 1.0
    band: FunctionalBand | None = None
    source: str = "score"
    level: float | None = field(init=False, default=None)  # the denominator of the latest ratio (None: first tick)
    _past: deque = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.history < 1:
            raise ValueError("OnsetScore.history must be at least 1")
        if not self.floor > 0:
            raise ValueError("OnsetScore.floor must be positive")
        if self.source not in ("score", "patch"):
            raise ValueError("OnsetScore.source must be score or patch")
        self._past = deque(maxlen=self.history)

    def reset(self) -> None:
        """Forget the recent level (with the policy's reset: leg start, end of recovery)."""
        self._past.clear()
        self.level = None

    def update(self, score: float) -> float:
        """The ratio for this tick's ``score``; the score then joins the recent level."""
        self.level = max(statistics.median(self._past), self.floor) if self._past else None
        ratio = score / self.level if self.level is not None else 1.0
        self._past.append(float(score))
        return float(ratio)

    def series(self, scores: np.ndarray, restarts: np.ndarray | None = None) -> np.ndarray:
        """Ratios of one score series starting at a reset (calibration: one call per window); the level also
        restarts at each tick ``restarts`` marks (a goal-conditioned policy's goal switches, as at deployment)."""
        tracker = OnsetScore(self.history, self.floor, source=self.source)
        out = []
        for i, s in enumerate(np.asarray(scores, float)):
            if restarts is not None and restarts[i]:
                tracker.reset()
            out.append(tracker.update(float(s)))
        return np.array(out)

    def bound(self, t: int) -> float:
        return self.band.bound(t) if self.band is not None else float("inf")

    def to_dict(self) -> dict:
        return {"history": self.history, "floor": self.floor, "band": self.band.to_dict() if self.band else None,
                "source": self.source}

    @staticmethod
    def from_dict(d: dict | None) -> "OnsetScore | None":
        if not d:
            return None
        return OnsetScore(int(d["history"]), float(d["floor"]), FunctionalBand.from_dict(d["band"]) if d.get("band") else None,
                          d.get("source", "score"))
