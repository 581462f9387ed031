"""`Perception`: what the OOD-aware policy makes of one observation — the record the tree reads from the blackboard.

Its own module, with numpy only, so the tree's behaviours (and `infer-bt validate`, `schema`, `nodes`) load without
torch or the compiled detector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Perception:
    """What the policy makes of one observation.

    Attributes:
        action: (v, ω) the policy would send.
        kl: KL[q(z|o) ‖ N(0, I)] (the paper's score, always reported).
        score: the detector's score (the KL, the Mahalanobis distance of μ, the patch or proximity score, as
            calibrated; after the alarm's smoother when it has one).
        bound: the band's upper bound on ``score`` at this time index.
        ood: score outside the band, or the onset ratio above its own bound (when the calibration has an onset
            channel); with a mission's ``detection.goal_check: detect``, also the goal check failing.
        heatmap: ``[H, 3W]`` where the score comes from, over the three cameras side by side (the patch score's
            distance map, or Grad-CAM of a posterior score).
        bin_scores, bin_ood: per bin (left, middle, right); side: the one side that stands out, or None.
        t_index: steps since the last reset (the band's time index, before clamping).
        onset, onset_bound: the score over its recent level (`OnsetScore`) and that ratio's bound; None without
            an onset channel. onset_level: that recent level (None on the first tick after a reset, too).
            onset_input: the score the onset channel read this tick (the patch score when the detector is the
            proximity score; else the score itself).
        lower_bound: a two-sided band's lower bound at this time index (None for a one-sided band); the tick is
            also OOD when the score is below it.
        change, change_bound: the change channel's score (the mean of its largest cell residuals against the
            previous frame) and its bound; None without a change channel. change_held: the channel holds an alarm (its score passed
            the bound within its last ``hold`` ticks); its bins are then OOD in ``bin_ood`` too.
        goal_distance_m, goal_bound_m: a goal-conditioned policy's distance head on the nearer of its chain's
            current and next goals (m), and the calibrated bound on it for a goal that can be reached; None for
            path followers. Beyond the bound the goal is out of reach (`goal_unreachable`): the reason a recovery
            gives, and what turns it into a look-about. By default that alone does not make the tick OOD: on a
            long route the head reads some reachable goal views beyond the bound for seconds at a time, while a
            goal from beyond a wall lifts the detector's score far over its band. goal_index: which goal of the
            chain is current. goal_since_m, goal_stall_m: how far the robot is from where its chain last moved on,
            and how far that may be (`GoalChain.stall_m`); beyond it the chain is stalled, the goal out of reach
            too, and the tick OOD: metres of driving toward a goal never reached are no misreading of one view.
        base: with the authors' rise rule (`ood.authors`), the mean of the first raw scores of its window: the level
            their recovery must get the KL below; None otherwise.
    """

    action: tuple[float, float]
    kl: float
    score: float
    bound: float
    ood: bool
    heatmap: np.ndarray
    bin_scores: np.ndarray
    bin_ood: np.ndarray
    side: str | None
    t_index: int
    onset: float | None = None
    onset_bound: float | None = None
    onset_level: float | None = None
    onset_input: float | None = None
    lower_bound: float | None = None
    change: float | None = None
    change_bound: float | None = None
    change_held: bool = False
    goal_distance_m: float | None = None
    goal_bound_m: float | None = None
    goal_index: int | None = None
    goal_since_m: float | None = None
    goal_stall_m: float | None = None
    base: float | None = None

    @property
    def goal_far(self) -> bool:
        """The distance head puts the chain's current and next goals beyond its calibrated bound."""
        return (self.goal_distance_m is not None and self.goal_bound_m is not None
                and self.goal_distance_m > self.goal_bound_m)

    @property
    def goal_stalled(self) -> bool:
        """The robot has gone further than ``goal_stall_m`` since its chain last moved on."""
        return (self.goal_since_m is not None and self.goal_stall_m is not None
                and self.goal_since_m > self.goal_stall_m)

    @property
    def goal_unreachable(self) -> bool:
        """The goal is not reachable from here: the distance head reads it beyond its bound, or the chain has
        stalled."""
        return self.goal_far or self.goal_stalled

    @property
    def onset_flag(self) -> bool:
        """A sudden onset: the onset channel above its bound, or the change channel holding an alarm (something
        appeared between two ticks)."""
        ratio = self.onset is not None and self.onset_bound is not None and self.onset > self.onset_bound
        return bool(ratio or self.change_held)

    @property
    def ood_everywhere(self) -> bool:
        """OOD with every heatmap bin OOD: nothing localised (a blackout lights every bin of a distance map)."""
        return bool(self.ood) and all(bool(b) for b in self.bin_ood)

    def describe(self) -> str:
        """The detector's reading in words: the score against its bound, and the onset channel when there is one."""
        if self.lower_bound is not None and self.score < self.lower_bound:
            text = f"score {self.score:.1f} < lower bound {self.lower_bound:.1f}"
        else:
            text = f"score {self.score:.1f} {'>' if self.score > self.bound else '<='} bound {self.bound:.1f}"
        if self.onset is not None:
            ratio = self.onset_bound is not None and self.onset > self.onset_bound
            text += f", onset {self.onset:.2f} {'>' if ratio else '<='} {self.onset_bound:.2f}"
        if self.change is not None and self.change_bound is not None:
            text += f", change {self.change:.2f} {'>' if self.change > self.change_bound else '<='} {self.change_bound:.2f}"
            if self.change_held:
                text += " (held)"
        if self.goal_unreachable:
            text += f"; the goal is not reachable from here ({self.goal_reason()})"
        return text

    def goal_reason(self) -> str:
        """Why the goal reads out of reach, in words (empty when it does not)."""
        why = []
        if self.goal_far:
            why.append(f"goal distance {self.goal_distance_m:.1f} m > bound {self.goal_bound_m:.1f} m")
        if self.goal_stalled:
            why.append(f"no goal reached in the last {self.goal_since_m:.1f} m > {self.goal_stall_m:.1f} m")
        return "; ".join(why)
