"""The paper's authors' recovery policy as deployed (``GNM_VAE_Inference._recovery_policy``), tick by tick.

Each tick of a recovery reads the KL, the hot-pixel counts of the three bands (as ``bin_scores``: a band's count
over the authors' 1500, `ood.authors`) and the odometry's yaw, and answers one command, or the end:

- **done** when the KL has fallen below the base: the mean of the first 10 KLs of the 40-tick window the detection
  came from;
- **backtrack** when every band is over 1500: first turn back to the yaw the recovery started at (when more than 10°
  off, at 0.3 rad/s), then replay the cached commands negated, newest first, one a tick, at most 20;
- **rotate** otherwise, toward the band with the fewest hot pixels: left at +0.3 rad/s, right at −0.3; the middle by
  their PD rule on the KL's change (kp = kd = 0.002, at most 0.5 rad/s, its sign flipped each tick). More than 30°
  from the starting yaw turns back toward it; more than 60 rotation ticks end the recovery;
- **failed** (ask for help) when the backtrack has replayed its 20 commands or the rotation has used its 60 ticks.

Their deployment passes the rotation cap a constant yaw (``navigate.py`` sets ``yaw = 0.0``), so the 30° cap never
binds there; here it reads the odometry, as the recovery code intends. Their middle band cannot reach 1500 hot
pixels (it holds 1152), so the backtrack is never chosen; both are kept as written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

W_RECOVER = 0.3  # rad/s
MAX_YAW_DEG = 30.0
BACK_YAW_DEG = 10.0
MAX_ROTATE_TICKS = 60
BACKTRACK_STEPS = 20
PD_KP = PD_KD = 0.002
PD_MAX = 0.5


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


@dataclass
class AuthorsRecovery:
    """One recovery, from its first tick. ``base``: the KL level that ends it; ``yaw_deg``: the yaw it started at;
    ``cached``: the commands before it, oldest first (the authors keep the last 20)."""

    base: float
    yaw_deg: float
    cached: list[tuple[float, float]] = field(default_factory=list)
    backtrack_step: int = -1
    rotate_step: int = -1
    backtrack_keep: bool = False
    first_pd: bool = True
    kl_last: float = 0.0
    w: float = W_RECOVER
    _pd_error: float = 0.0
    mode: str = ""

    def step(self, kl: float, bin_scores, yaw_deg: float) -> tuple[str, tuple[float, float]]:
        """One tick: (``running`` and the command, ``done`` or ``failed`` and a stop)."""
        over = np.asarray(bin_scores, float) > 1.0
        backtrack = False
        if over.all():
            mode = "backtrack"
            if not self.backtrack_keep:
                self.backtrack_step += 1
            backtrack = self.backtrack_step < BACKTRACK_STEPS
            rotate = False
        else:
            self.rotate_step += 1
            rotate = self.rotate_step <= MAX_ROTATE_TICKS
            mode = ("left", "mid", "right")[int(np.argmin(np.asarray(bin_scores, float)))]
        if self.backtrack_keep:
            mode, rotate, backtrack = "backtrack", False, True
        if mode != "mid":
            self.first_pd = True
        self.mode = mode
        off = _wrap_deg(yaw_deg - self.yaw_deg)
        if backtrack:
            if kl < self.base:
                return "done", (0.0, 0.0)
            if abs(off) > BACK_YAW_DEG:  # back to the starting yaw, then backtrack
                self.backtrack_keep = True
                return "running", (0.0, -W_RECOVER if off > 0 else W_RECOVER)
            self.backtrack_keep = False
            self.yaw_deg = yaw_deg
            k = len(self.cached) - 1 - self.backtrack_step
            v, w = self.cached[k] if k >= 0 else (0.0, 0.0)
            return "running", (-v, -w)
        if rotate:
            if kl < self.base:
                return "done", (0.0, 0.0)
            if abs(off) > MAX_YAW_DEG:
                return "running", (0.0, -W_RECOVER if off > 0 else W_RECOVER)
            if mode == "left":
                return "running", (0.0, W_RECOVER)
            if mode == "right":
                return "running", (0.0, -W_RECOVER)
            return "running", (0.0, self._pd(kl))
        return "failed", (0.0, 0.0)

    def _pd(self, kl: float) -> float:
        """The middle band's rule: turn at 0.3 first, then by the KL's change, the sign flipped each tick."""
        if self.first_pd:
            self.kl_last, self.w, self.first_pd, self._pd_error = kl, W_RECOVER, False, 0.0
            return self.w
        error = kl - self.kl_last
        out = min(max(PD_KP * error + PD_KD * (error - self._pd_error), -PD_MAX), PD_MAX)
        self._pd_error, self.kl_last = error, kl
        self.w = out if self.w < 0 else -out
        return self.w


def yaw_deg(pose) -> float:
    return math.degrees(float(pose[2]))
