"""Functional conformal prediction: a time-varying upper bound on the OOD score from nominal trajectories.

Calibration trajectories (score series chunked to T steps) are split into C_μ, which gives the per-step mean μ_t
(and, for the modulated band, a per-step scale m_t), and C_w, whose n max-deviations give the width: the
⌈(n+1)(1−α)⌉-th smallest of max_t (s_t − μ_t) / m_t. The bound is μ_t + w·m_t (m_t ≡ 1 for the plain band).
With too few trajectories for the requested α that rank exceeds n and the width is infinite — the band then
never flags, and `FunctionalBand.finite` says so instead of clipping silently.

A two-sided band (``sides = 2``) also has a lower bound μ_t − w_low·m_t, with its own width from the max-deviations
below the mean, each side at α/2 (so a nominal window leaves the band in at most a fraction α, by the union bound).
It is what a score that can *fall* for an OOD input needs: the VIB's KL drops for a black frame, whose posterior
lands near the prior.

Time index: t is the number of steps since the policy state was last reset (leg start, end of recovery),
clamped to T−1; calibration chunks start at such a reset, so deployment and calibration align.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..output_files import write_atomic
from ..specfile import finite_number


def conformal_rank(n: int, alpha: float) -> int:
    """The 1-based rank ⌈(n+1)(1−α)⌉ of the width among n calibration scores (may exceed n)."""
    return int(math.ceil((n + 1) * (1.0 - alpha) - 1e-12))


def conformal_width(scores: np.ndarray, alpha: float) -> float:
    """The finite-sample conformal quantile; ``inf`` when the rank exceeds the number of scores."""
    scores = np.sort(np.asarray(scores, float))
    k = conformal_rank(len(scores), alpha)
    return float(scores[k - 1]) if 1 <= k <= len(scores) else math.inf


def sustained(flags: np.ndarray, n: int) -> np.ndarray:
    """``flags [W, T]`` → True where a tick and the ``n − 1`` before it are all True: the alarms of a detector that
    waits for ``n`` consecutive ticks (the tree's ``n_consecutive``)."""
    return _running_min(np.asarray(flags, float), n) > 0.5


def _running_min(x: np.ndarray, n: int) -> np.ndarray:
    """``x [W, T]`` → the minimum of each tick and the ``n − 1`` before it (−inf where fewer than n ticks exist)."""
    out = np.full(x.shape, -np.inf)
    for t in range(n - 1, x.shape[1]):
        out[:, t] = x[:, t - n + 1 : t + 1].min(1)
    return out


@dataclass
class FunctionalBand:
    """An upper band ``mu[t] + width * mod[t]`` over T steps.

    ``run`` is the number of consecutive ticks above the band that count as one alarm: the width is the conformal
    quantile of each calibration window's largest deviation held for ``run`` ticks, so a detector that waits for
    ``run`` (or more) consecutive ticks raises a false alarm in at most a fraction α of nominal windows. With
    ``run = 1`` (the paper's band) every tick above it is an alarm, and a debounced detector is more conservative
    than α.
    """

    mu: np.ndarray
    width: float
    mod: np.ndarray
    alpha: float
    n_mu: int
    n_w: int
    kind: str = "plain"
    run: int = 1
    lower_width: float | None = None  # None: one-sided (upper bound only)
    # the C_w windows' largest deviations (upper side, and lower for a two-sided band), sorted: what the width is the
    # conformal quantile of, kept so the band can be re-levelled at another α (`at`); None for bands saved without
    deviations: np.ndarray | None = None
    lower_deviations: np.ndarray | None = None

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

    @property
    def sides(self) -> int:
        return 1 if self.lower_width is None else 2

    def lower(self, t: int) -> float:
        """The lower bound at ``t`` (−inf for a one-sided band)."""
        if self.lower_width is None:
            return -math.inf
        t = min(max(int(t), 0), self.T - 1)
        return float(self.mu[t] - self.lower_width * self.mod[t])

    def lowers(self) -> np.ndarray:
        if self.lower_width is None:
            return np.full(self.T, -np.inf)
        return self.mu - self.lower_width * self.mod

    def deviation(self, t: int, score: float) -> float:
        """How far ``score`` is from the mean function at ``t``, in band widths: above 1 exactly when it is outside
        the band (above it, or below a two-sided band's lower bound). Monotone in the score for a one-sided band."""
        t = min(max(int(t), 0), self.T - 1)
        d = (float(score) - self.mu[t]) / self.mod[t]
        if d >= 0 or self.lower_width is None:
            return d / self.width if self.width > 0 else math.copysign(math.inf, d) if d else 0.0
        return -d / self.lower_width if self.lower_width > 0 else math.inf

    def outside(self, windows: np.ndarray) -> np.ndarray:
        """``windows [W, ≤T]`` → True per tick where the score is above the band (or below a two-sided one)."""
        windows = np.asarray(windows, float)
        n = windows.shape[1]
        return (windows > self.bounds()[None, :n]) | (windows < self.lowers()[None, :n])

    def alarms(self, windows: np.ndarray) -> np.ndarray:
        """``windows [W, ≤T]`` of scores → whether each holds ``run`` consecutive ticks outside the band."""
        return sustained(self.outside(windows), self.run).any(1)

    @staticmethod
    def fit(trajectories: np.ndarray, alpha: float, modulated: bool = False, rng: np.random.Generator | None = None,
            run: int = 1, sides: int = 1) -> "FunctionalBand":
        """Fit from ``trajectories [n, T]`` of nominal scores; a random half (seeded) goes to C_μ, the rest to C_w.
        ``run``: consecutive ticks above the band that make one alarm (see the class). ``sides = 2`` adds the lower
        bound, each side's width at α/2."""
        if sides not in (1, 2):
            raise ValueError(f"FunctionalBand.fit: sides must be 1 or 2, not {sides}")
        x = np.asarray(trajectories, float)
        if x.ndim != 2 or len(x) < 2:
            raise ValueError("need at least 2 calibration trajectories of equal length")
        if not 1 <= run <= x.shape[1]:
            raise ValueError(f"FunctionalBand.fit: run must be between 1 and the window length {x.shape[1]}, not {run}")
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
        side_alpha = alpha if sides == 1 else alpha / 2
        dev = np.sort(_running_min((c_w - mu) / mod, run).max(1))
        low_dev = np.sort(_running_min((mu - c_w) / mod, run).max(1)) if sides == 2 else None
        lower = conformal_width(low_dev, side_alpha) if low_dev is not None else None
        return FunctionalBand(mu, conformal_width(dev, side_alpha), mod, alpha, len(c_mu), len(c_w),
                              "modulated" if modulated else "plain", run, lower, dev, low_dev)

    def at(self, alpha: float) -> "FunctionalBand":
        """The same band at significance ``alpha``: the same mean function and scale, the width(s) the conformal
        quantile of the same calibration deviations (what `fit` on the same windows and split gives). A ValueError
        for a band saved without its deviations."""
        if self.deviations is None or (self.lower_width is not None and self.lower_deviations is None):
            raise ValueError("this band was saved without its calibration deviations; recalibrate to re-level it")
        if not 0 < alpha < 1:
            raise ValueError("alpha must be in (0, 1)")
        side = alpha if self.lower_width is None else alpha / 2
        lower = conformal_width(self.lower_deviations, side) if self.lower_deviations is not None else None
        return FunctionalBand(self.mu, conformal_width(self.deviations, side), self.mod, float(alpha), self.n_mu,
                              self.n_w, self.kind, self.run, lower, self.deviations, self.lower_deviations)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "alpha": self.alpha, "width": self.width if self.finite else None,
             "mu": self.mu.tolist(), "mod": self.mod.tolist(), "n_mu": self.n_mu, "n_w": self.n_w, "run": self.run}
        if self.lower_width is not None:  # additive: one-sided bands are written as before
            d.update(sides=2, lower_width=self.lower_width if math.isfinite(self.lower_width) else None)
        for key, v in (("deviations", self.deviations), ("lower_deviations", self.lower_deviations)):
            if v is not None:  # additive
                d[key] = [float(x) if math.isfinite(x) else None for x in v]
        return d

    @staticmethod
    def from_dict(d: dict) -> "FunctionalBand":
        """Inverse of `to_dict`, checked for sense: a band that cannot fire (an infinite, NaN or absurd width) or
        that its own calibration could not have produced (a width that is not the conformal quantile of its stored
        deviations, unsorted deviations, a scale that is not normalised) is a ValueError, not a band."""
        if not isinstance(d, dict):
            raise ValueError("band: not a mapping")
        mu, mod = _series(d, "mu"), _series(d, "mod")
        if len(mu) != len(mod):
            raise ValueError("band: mu and mod must be lists of the same length")
        if not (mod > 0).all():
            raise ValueError("band: mod must be positive")
        kind = d.get("kind")
        if kind not in ("plain", "modulated"):
            raise ValueError(f"band: kind must be plain or modulated, not {kind!r}")
        if kind == "plain" and not (mod == 1.0).all() or kind == "modulated" and abs(float(mod.mean()) - 1.0) > 1e-6:
            raise ValueError(f"band: a {kind} band's mod is {'all 1' if kind == 'plain' else 'normalised to a mean of 1'}")
        alpha = _real(d, "alpha")
        if not 0 < alpha < 1:
            raise ValueError("band: alpha must be in (0, 1)")
        run, sides = _count(d, "run", 1, len(mu), 1), _count(d, "sides", 1, 2, 1)
        n_mu, n_w = _count(d, "n_mu", 1, MAX_WINDOWS), _count(d, "n_w", 1, MAX_WINDOWS)
        side_alpha = alpha if sides == 1 else alpha / 2
        if conformal_rank(n_w, side_alpha) > n_w:
            raise ValueError(f"band: {n_w} calibration windows cannot give a finite band at alpha {alpha:g}: it could "
                             "never fire (calibrate on more data, or at a larger alpha)")
        scale = max(float(np.abs(mu).max()), 1.0) * WIDTH_LIMIT / float(mod.max())
        # with stored deviations the width must be their quantile (checked below), whatever its sign
        width = _width(d, "width", scale, d.get("deviations") is not None)
        lower = _width(d, "lower_width", scale, d.get("lower_deviations") is not None) if sides == 2 else None
        devs: list[np.ndarray | None] = []
        for key, w in (("deviations", width), ("lower_deviations", lower)):
            v = d.get(key)
            if v is None or w is None:
                devs.append(None)
                continue
            if not isinstance(v, list) or len(v) != n_w or not all(x is None or finite_number(x) for x in v):
                raise ValueError(f"band: {key} must be n_w ({n_w}) numbers")
            x = np.array([math.inf if e is None else float(e) for e in v])
            if (np.diff(x) < 0).any():
                raise ValueError(f"band: {key} must be sorted numbers")
            expect = conformal_width(x, side_alpha)
            if not math.isclose(w, expect, rel_tol=WIDTH_TOLERANCE, abs_tol=1e-12):
                raise ValueError(f"band: its width {w!r} is not the conformal quantile of its {key} ({expect!r}); "
                                 "the file was edited or damaged; recalibrate")
            devs.append(x)
        return FunctionalBand(mu, width, mod, alpha, n_mu, n_w, str(kind), run, lower, *devs)

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        write_atomic(path, json.dumps({**self.to_dict(), **(extra or {})}, indent=1))


MAX_T = 100_000  # steps in a band's mean function
MAX_WINDOWS = 10_000_000  # calibration windows on either side of the split
WIDTH_LIMIT = 1e6  # a width beyond this many times the mean function's scale is not what calibration produces
# a width read back differs from the conformal quantile of its stored deviations by float32 rounding of the scores
# (shipped bands: up to 2.2e-6); an edited width (a digit changed in its first four) is far outside this
WIDTH_TOLERANCE = 1e-4


def _real(d: dict, key: str) -> float:
    if not finite_number(d.get(key)):
        raise ValueError(f"band: {key} must be a finite number, not {d.get(key)!r}")
    return float(d[key])


def _count(d: dict, key: str, lo: int, hi: int, default: int | None = None) -> int:
    v = d.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise ValueError(f"band: {key} must be a whole number between {lo} and {hi}, not {v!r}")
    return v


def _series(d: dict, key: str) -> np.ndarray:
    v = d.get(key)
    if not isinstance(v, list) or not 1 <= len(v) <= MAX_T or not all(finite_number(x) for x in v):
        raise ValueError(f"band: {key} must be a list of 1 to {MAX_T} finite numbers")
    return np.asarray(v, float)


def _width(d: dict, key: str, limit: float, checked: bool) -> float:
    """A band's width: finite and within ``limit``; positive unless ``checked`` against stored deviations (a tiny
    calibration's quantile can be negative: every held window below the mean)."""
    v = d.get(key)
    if v is None:
        raise ValueError(f"band: {key} is null: the band is infinite and could never fire (too few calibration "
                         "windows for its alpha)")
    w = _real(d, key)
    if not (-limit if checked else 0) < w <= limit:
        raise ValueError(f"band: {key} {w!r} is not a width calibration produces ({'positive, ' if not checked else ''}"
                         f"at most {limit:.3g} for this band's scale)")
    return w


def chunk(series: list[np.ndarray], T: int) -> np.ndarray:
    """Cut score series into non-overlapping chunks of T steps (each chunk restarts the time index)."""
    out = [s[i : i + T] for s in series for i in range(0, len(s) - T + 1, T)]
    return np.array(out) if out else np.zeros((0, T))
