"""`ChangeChannel`: what the previous frame cannot explain — an alarm channel for things that appear within a tick.

Why beside the score's band and the onset channel: a pedestrian who steps in 0.8-1.3 m from a side camera shows
only its legs (each camera sees 36° vertically, so the ground is visible only from 1.55 m on), and legs without
ground contact look like trunks further away, so the detector's score barely moves. What does give it away is time:
between two ticks the static world only slides by a few pixels (the robot's own motion), while something that
appears, or moves fast close by, cannot be matched by any small shift of the previous frame. This channel reads the
camera images, so it is the same for every detector.

Per tick, the three cameras side by side are averaged down by ``downsample``; for each ``cell`` × ``cell`` block the
*residual* is the smallest mean absolute colour difference (summed over RGB, in [0, 1] units) between this frame and
the previous one shifted by up to ±``shift`` pixels across and ±``shift_rows`` down or up, the shifts centred on the
column shift the robot's own yaw change implies. The frame's change score is the mean of its ``top_k`` largest cell
residuals: a pedestrian appearing 1 m away changes a large area at once, while the strongest nominal changes (a
walker's legs two metres ahead changing stride, the edge of a box) change one or two cells. It has its own
functional conformal band (nominal windows from a reset, like the other channels, at ``alpha``). Once the score is
above it, the tick is OOD for ``hold`` ticks — a tree that waits for ``n_consecutive`` OOD ticks sees a one-tick
appearance — and those of the ``top_k`` cells above the bound say where: their bins are OOD too, and the appearance counts as a sudden onset
(`Perception.onset_flag`).

The first tick after a reset has no previous frame: its score is 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .band import FunctionalBand
from .fast_path import camera_panorama, change_residual


def panorama(images: np.ndarray, downsample: int) -> np.ndarray:
    """``[3, H, W, 3]`` camera images (uint8, or floats in [0, 1]) → ``[H/d, 3W/d, 3]`` float32 in [0, 1], the
    cameras side by side, each ``d × d`` block averaged."""
    x = np.asarray(images)
    x = x.astype(np.float32) / 255.0 if x.dtype == np.uint8 else x.astype(np.float32)
    p = np.concatenate(list(x), axis=1)
    d = downsample
    H, W = (p.shape[0] // d) * d, (p.shape[1] // d) * d
    return np.ascontiguousarray(p[:H, :W].reshape(H // d, d, W // d, d, 3).mean((1, 3)), np.float32)


def residual_reference(prev: np.ndarray, cur: np.ndarray, shift: int, shift_rows: int, cell: int,
                       centre: int = 0) -> np.ndarray:
    """The plain path of `fast_path.change_residual`: per cell, the smallest mean |cur − shifted prev| (summed over
    colour) over column shifts ``centre − shift … centre + shift`` and row shifts ``−shift_rows … shift_rows``;
    pixels shifted in from outside the frame repeat its edge."""
    H, W, _ = cur.shape
    pad_x = shift + abs(centre)
    P = np.pad(prev, ((shift_rows, shift_rows), (pad_x, pad_x), (0, 0)), mode="edge")
    best = np.full((H // cell, W // cell), np.inf, np.float32)
    for dy in range(-shift_rows, shift_rows + 1):
        for dx in range(centre - shift, centre + shift + 1):
            # the previous frame's pixel (y + dy, x − dx): content that moved right by dx lines up
            d = np.abs(cur - P[shift_rows + dy: shift_rows + dy + H, pad_x - dx: pad_x - dx + W]).sum(-1)
            cells = d[: H // cell * cell, : W // cell * cell].reshape(H // cell, cell, W // cell, cell).mean((1, 3))
            np.minimum(best, cells.astype(np.float32), out=best)
    return best


@dataclass(frozen=True)
class ChangeReading:
    """One tick of the change channel: the frame's score, its bound, whether the channel holds an alarm, and where
    (per bin: left, middle, right, from the cells above the bound when it fired)."""

    score: float
    bound: float
    held: bool
    bins: tuple[bool, bool, bool]


@dataclass
class ChangeChannel:
    """Per-cell residual of this frame against the ego-shifted previous one; its band; the hold.

    Attributes:
        downsample: camera pixels averaged per side before matching (2: 48 × 64 cameras → 24 × 96 side by side).
        cell: block side, in downsampled pixels.
        shift, shift_rows: the largest shift searched across and down/up (downsampled pixels).
        hold: ticks the channel stays OOD after its score passed the bound.
        top_k: how many of the largest cell residuals the score is the mean of.
        focal_px: the cameras' focal length in downsampled pixels, for the yaw compensation (0: none).
        band: the conformal band on the score (None until calibrated: then it never flags).
    """

    downsample: int = 2
    cell: int = 4
    shift: int = 4
    shift_rows: int = 2
    hold: int = 10
    top_k: int = 5
    focal_px: float = 0.0
    band: FunctionalBand | None = None
    _prev: np.ndarray | None = field(init=False, default=None, repr=False)
    _prev_yaw: float | None = field(init=False, default=None, repr=False)
    _left: int = field(init=False, default=0, repr=False)
    _bins: tuple[bool, bool, bool] = field(init=False, default=(False, False, False), repr=False)

    def __post_init__(self) -> None:
        for name in ("downsample", "cell", "hold", "top_k"):
            if getattr(self, name) < 1:
                raise ValueError(f"ChangeChannel.{name} must be at least 1")
        if self.shift < 0 or self.shift_rows < 0:
            raise ValueError("ChangeChannel.shift and shift_rows must not be negative")
        if not (self.focal_px >= 0 and math.isfinite(self.focal_px)):
            raise ValueError("ChangeChannel.focal_px must be a finite number ≥ 0")

    def reset(self) -> None:
        """Forget the previous frame and any held alarm (with the policy's reset)."""
        self._prev, self._prev_yaw, self._left, self._bins = None, None, 0, (False, False, False)

    def centre(self, yaw: float | None) -> int:
        """The column shift the robot's yaw change since the previous frame implies (turning left slides the world
        right)."""
        if yaw is None or self._prev_yaw is None or self.focal_px <= 0:
            return 0
        d = (float(yaw) - self._prev_yaw + math.pi) % (2 * math.pi) - math.pi
        return int(round(d * self.focal_px))

    def cells(self, images: np.ndarray, yaw: float | None = None) -> np.ndarray:
        """This frame's per-cell residual against the previous one (zeros after a reset); the frame is kept."""
        x = np.asarray(images)
        cur = (camera_panorama(np.ascontiguousarray(x), self.downsample) if x.dtype == np.uint8
               else panorama(x, self.downsample))
        if self._prev is None or self._prev.shape != cur.shape:
            out = np.zeros((cur.shape[0] // self.cell, cur.shape[1] // self.cell), np.float32)
        else:
            out = change_residual(self._prev, cur, self.shift, self.shift_rows, self.cell, self.centre(yaw))
        self._prev, self._prev_yaw = cur, (None if yaw is None else float(yaw))
        return out

    def top(self, res: np.ndarray) -> np.ndarray:
        """Flat indices of the ``top_k`` largest cells of ``res``."""
        flat = res.ravel()
        k = min(self.top_k, flat.size)
        return np.argpartition(flat, flat.size - k)[flat.size - k:]

    def score(self, res: np.ndarray) -> float:
        """The frame's change score: the mean of its ``top_k`` largest cell residuals."""
        return float(res.ravel()[self.top(res)].mean())

    def series(self, frames: np.ndarray, yaws: np.ndarray | None = None) -> np.ndarray:
        """Scores of one frame sequence from a reset (calibration: one call per window)."""
        c = ChangeChannel(self.downsample, self.cell, self.shift, self.shift_rows, self.hold, self.top_k, self.focal_px)
        return np.array([c.score(c.cells(f, None if yaws is None else yaws[i])) for i, f in enumerate(frames)])

    def update(self, t: int, images: np.ndarray, yaw: float | None = None) -> ChangeReading:
        """Tick ``t`` (steps since the reset) with this tick's camera images and the robot's yaw."""
        res = self.cells(images, yaw)
        score = self.score(res)
        bound = self.band.bound(t) if self.band is not None else math.inf
        if score > bound:
            w = res.shape[1]
            top = self.top(res)
            cols = top[res.ravel()[top] > bound] % w  # the top cells above the bound: where it appeared
            self._bins = tuple(bool(((cols >= k * w // 3) & (cols < (k + 1) * w // 3)).any())  # type: ignore[assignment]
                               for k in range(3))
            self._left = self.hold
        held = self._left > 0
        if held:
            self._left -= 1
        else:
            self._bins = (False, False, False)
        return ChangeReading(score, bound, held, self._bins)

    def to_dict(self) -> dict:
        return {"downsample": self.downsample, "cell": self.cell, "shift": self.shift, "shift_rows": self.shift_rows,
                "hold": self.hold, "top_k": self.top_k, "focal_px": self.focal_px, "band": self.band.to_dict() if self.band else None}

    @staticmethod
    def from_dict(d: dict | None) -> "ChangeChannel | None":
        if not d:
            return None
        return ChangeChannel(int(d["downsample"]), int(d["cell"]), int(d["shift"]), int(d["shift_rows"]),
                             int(d["hold"]), int(d["top_k"]), float(d["focal_px"]),
                             FunctionalBand.from_dict(d["band"]) if d.get("band") else None)
