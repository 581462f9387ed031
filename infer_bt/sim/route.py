"""The route centreline: built from segment specs, sampled densely, with projection and lookup by arc length."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .spec import SegmentSpec

DS = 0.25  # centreline sample spacing (m)
LEAD_M = 3.0  # straight centreline before the start and after the end, so the world can be capped behind them
PATH_HALF_WIDTH = 0.45  # the painted strip
HALF_WIDTH = {"corridor": 1.6, "plaza": 8.5, "park": 9.0}  # tube half-width per segment kind
KIND_ID = {"corridor": 0, "plaza": 1, "park": 2}
CORNER_RADIUS = 3.0
MAX_HEADING = np.deg2rad(90.0)
OPEN_KAPPA_MAX = 1.0 / 12.0  # keeps the inner hedge/facade offset curve from folding


@dataclass
class Route:
    """A dense centreline.

    Attributes:
        pts: ``(N, 2)`` samples. ``s``: ``(N,)`` arc length, 0 at the start, ``length`` at the end (lead-in and
            lead-out samples have ``s < 0`` and ``s > length``). ``heading``: ``(N,)`` tangent angle.
        seg: ``(N,)`` index of the segment spec each sample belongs to. ``half_width``: ``(N,)`` tube half-width.
        segments: the specs, with ``bounds[i] = (s0, s1)`` their arc-length ranges.
    """

    pts: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    seg: np.ndarray
    half_width: np.ndarray
    segments: list[SegmentSpec]
    bounds: list[tuple[float, float]]
    length: float

    @property
    def normals(self) -> np.ndarray:
        """Left-pointing unit normals ``(N, 2)``."""
        return np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=1)

    def index_at(self, s: float) -> int:
        return int(np.clip(np.searchsorted(self.s, s), 0, len(self.s) - 1))

    def pose_at(self, s: float, lateral: float = 0.0) -> np.ndarray:
        """``(x, y, heading)`` at arc length ``s`` and signed lateral offset (left positive)."""
        s = float(np.clip(s, self.s[0], self.s[-1]))
        x = np.interp(s, self.s, self.pts[:, 0])
        y = np.interp(s, self.s, self.pts[:, 1])
        h = np.interp(s, self.s, np.unwrap(self.heading))
        return np.array([x - np.sin(h) * lateral, y + np.cos(h) * lateral, h])

    def project(self, p: np.ndarray, hint: int | None = None, window: int = 60) -> tuple[int, float, float]:
        """Nearest centreline sample to ``p``: ``(index, s, lateral)``.

        Args:
            hint: the previous index; only ``±window`` samples around it are searched (tracking), else all.
        """
        if hint is None:
            lo, hi = 0, len(self.s)
        else:
            lo, hi = max(0, hint - window), min(len(self.s), hint + window + 1)
        d = self.pts[lo:hi] - p
        i = lo + int(np.argmin(np.einsum("ij,ij->i", d, d)))
        n = np.array([-np.sin(self.heading[i]), np.cos(self.heading[i])])
        t = np.array([np.cos(self.heading[i]), np.sin(self.heading[i])])
        rel = p - self.pts[i]
        return i, float(self.s[i] + rel @ t), float(rel @ n)


def _corridor_kappa(spec: SegmentSpec, n: int, heading0: float, rng: np.random.Generator) -> np.ndarray:
    kappa = np.zeros(n)
    length = n * DS
    arc = np.pi / 2 * CORNER_RADIUS
    max_turns = int(max(0, (length - 6.0) // (arc + 8.0)))
    turns = spec.turns if spec.turns is not None else int(rng.integers(0, max_turns + 1))
    turns = min(turns, max_turns)
    if turns == 0:
        return kappa
    # corners spaced evenly with jitter; each alternates toward / back to the route's main direction
    slot = length / (turns + 1)
    heading = heading0
    for k in range(turns):
        centre = slot * (k + 1) + rng.uniform(-0.2, 0.2) * slot
        i0 = int((centre - arc / 2) / DS)
        i1 = i0 + int(round(arc / DS))
        if abs(heading) > 1e-3:
            sign = -np.sign(heading)
        else:
            sign = rng.choice([-1.0, 1.0])
        kappa[max(i0, 0) : min(i1, n)] = sign / CORNER_RADIUS
        heading += sign * np.pi / 2
    return kappa


def _open_kappa(spec: SegmentSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    s = np.arange(n) * DS
    if spec.kind == "park":
        amp = rng.uniform(0.6, 1.0) * OPEN_KAPPA_MAX
        lam = rng.uniform(18.0, 32.0)
        return amp * np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi))
    # plaza: gentle piecewise-constant bends
    kappa = np.zeros(n)
    i = 0
    while i < n:
        piece = int(rng.uniform(8.0, 15.0) / DS)
        kappa[i : i + piece] = rng.uniform(-1.0, 1.0) / 20.0
        i += piece
    return kappa


def build_route(segments: list[SegmentSpec], rng: np.random.Generator, max_tries: int = 20) -> Route:
    """Build a centreline from segment specs; the seeded generator fixes every bend.

    Headings stay within ±90° of the +x axis (the route never folds back), and a route whose far-apart parts
    come too close for their tubes to fit is rebuilt with the next draw of ``rng`` (deterministic for a seed).
    """
    for _ in range(max_tries):
        route = _build_once(segments, rng)
        if _tube_fits(route):
            return route
    raise ValueError("could not lay out a non-overlapping route for these segments; make segments longer")


def _build_once(segments: list[SegmentSpec], rng: np.random.Generator) -> Route:
    heading = 0.0
    headings, seg_ids, bounds = [], [], []
    s0 = 0.0
    for k, spec in enumerate(segments):
        n = max(1, int(round(spec.length_m / DS)))
        if spec.kind == "corridor":
            kappa = _corridor_kappa(spec, n, heading, rng)
            for i in range(n):
                headings.append(heading)
                heading = float(np.clip(heading + kappa[i] * DS, -MAX_HEADING, MAX_HEADING))
        else:
            kappa = _open_kappa(spec, n, rng)
            for i in range(n):
                headings.append(heading)
                # pull back toward the main direction so open segments never exceed the heading limit
                k_i = np.clip(kappa[i] - 0.06 * heading * abs(heading), -OPEN_KAPPA_MAX, OPEN_KAPPA_MAX)
                heading = float(np.clip(heading + k_i * DS, -MAX_HEADING, MAX_HEADING))
        seg_ids += [k] * n
        bounds.append((s0, s0 + n * DS))
        s0 += n * DS
    length = s0
    lead = int(LEAD_M / DS)
    h = np.array([headings[0]] * lead + headings + [heading] * (lead + 1))
    seg = np.array([0] * lead + seg_ids + [len(segments) - 1] * (lead + 1))
    s = (np.arange(len(h)) - lead) * DS
    steps = np.stack([np.cos(h), np.sin(h)], axis=1) * DS
    pts = np.concatenate([[[0.0, 0.0]], np.cumsum(steps[:-1], axis=0)])
    pts -= pts[lead]  # the start (s = 0) is the origin
    half = np.array([HALF_WIDTH[segments[i].kind] for i in seg])
    return Route(pts=pts, s=s, heading=h, seg=seg, half_width=half, segments=list(segments), bounds=bounds, length=length)


def _tube_fits(route: Route) -> bool:
    step = max(int(1.0 / DS), len(route.s) // 1500)  # bounds the pairwise check on very long routes
    p = route.pts[::step]
    s = route.s[::step]
    w = route.half_width[::step]
    d = np.linalg.norm(p[:, None] - p[None, :], axis=2)
    need = w[:, None] + w[None, :] + 1.0
    far_along = np.abs(s[:, None] - s[None, :]) > 2.0 * need + 2.0
    return not np.any(far_along & (d < need))
