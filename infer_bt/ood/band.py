"""Functional conformal prediction: a time-varying upper bound on the OOD score from nominal trajectories.

Calibration trajectories (score series chunked to T steps) are split into C_μ, which gives the per-step mean μ_t
(and, for the modulated band, a per-step scale m_t), and C_w, whose n max-deviations give the width: the
⌈(n+1)(1−α)⌉-th smallest of max_t (s_t − μ_t) / m_t. The bound is μ_t + w·m_t (m_t ≡ 1 for the plain band).
With too few trajectories for the requested α that rank exceeds n and the width is infinite — the band then
never flags, and `FunctionalBand.finite` says so instead of clipping silently.

Time index: t is the number of steps since the policy state was last reset (leg start, end of recovery),
clamped to T−1; calibration chunks start at such a reset, so deployment and calibration align.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..specfile import write_atomic


def conformal_rank(n: int, alpha: float) -> int:
    """The 1-based rank ⌈(n+1)(1−α)⌉ of the width among n calibration scores (may exceed n)."""
    return int(math.ceil((n + 1) * (1.0 - alpha) - 1e-12))


def conformal_width(scores: np.ndarray, alpha: float) -> float:
    """The finite-sample conformal quantile; ``inf`` when the rank exceeds the number of scores."""
    scores = np.sort(np.asarray(scores, float))
    k = conformal_rank(len(scores), alpha)
    return float(scores[k - 1]) if 1 <= k <= len(scores) else math.inf


@dataclass
class FunctionalBand:
    """An upper band ``mu[t] + width * mod[t]`` over T steps."""

    mu: np.ndarray
    width: float
    mod: np.ndarray
    alpha: float
    n_mu: int
    n_w: int
    kind: str = "plain"

    @property
    def T(self) -> int:
        return len(self.mu)

    @property
    def finite(self) -> bool:
        return math.isfinite(self.width)

    def bound(self, t: int) -> float:
        t = min(max(int(t), 0), self.T - 1)
        return float(self.mu[t] + self.width * self.mod[t])

    def bounds(self) -> np.ndarray:
        return self.mu + self.width * self.mod

    @staticmethod
    def fit(trajectories: np.ndarray, alpha: float, modulated: bool = False, rng: np.random.Generator | None = None) -> "FunctionalBand":
        """Fit from ``trajectories [n, T]`` of nominal scores; a random half (seeded) goes to C_μ, the rest to C_w."""
        x = np.asarray(trajectories, float)
        if x.ndim != 2 or len(x) < 2:
            raise ValueError("need at least 2 calibration trajectories of equal length")
        rng = rng or np.random.default_rng(0)
        perm = rng.permutation(len(x))
        half = len(x) // 2
        c_mu, c_w = x[perm[:half]], x[perm[half:]]
        mu = c_mu.mean(0)
        if modulated:
            mod = np.maximum(np.abs(c_mu - mu).max(0), 1e-6)
            mod = mod / mod.mean()
        else:
            mod = np.ones_like(mu)
        dev = ((c_w - mu) / mod).max(1)
        return FunctionalBand(mu, conformal_width(dev, alpha), mod, alpha, len(c_mu), len(c_w), "modulated" if modulated else "plain")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "alpha": self.alpha, "width": self.width if self.finite else None,
                "mu": self.mu.tolist(), "mod": self.mod.tolist(), "n_mu": self.n_mu, "n_w": self.n_w}

    @staticmethod
    def from_dict(d: dict) -> "FunctionalBand":
        w = d["width"]
        return FunctionalBand(np.array(d["mu"]), math.inf if w is None else float(w), np.array(d["mod"]), d["alpha"], d["n_mu"], d["n_w"], d["kind"])

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        write_atomic(path, json.dumps({**self.to_dict(), **(extra or {})}, indent=1))


def chunk(series: list[np.ndarray], T: int) -> np.ndarray:
    """Cut score series into non-overlapping chunks of T steps (each chunk restarts the time index)."""
    out = [s[i : i + T] for s in series for i in range(0, len(s) - T + 1, T)]
    return np.array(out) if out else np.zeros((0, T))
