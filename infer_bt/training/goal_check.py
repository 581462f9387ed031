"""The goal check of a goal-conditioned policy: a conformal bound on its distance head for goals it can reach.

On nominal episodes, each frame paired with the goal a chain would show it (`oracle_goal_index`) and with the one
after it, the policy reads its distance to the nearer of the two, as the step does (`OODAwarePolicy.step`: one
goal view the head misreads does not make the route unreachable). A goal the robot can reach reads within a few
metres; one it cannot (a view from beyond a wall, from another route) reads far, since training labels goals from
other routes far. The bound is the split-conformal (1 − α) quantile, over the fit episodes, of each episode's
largest distance sustained for ``run`` consecutive ticks (the tree's debounce), so a nominal episode passes it
with probability at most α; the held-out episodes give the measured rate.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from ..policy.gnm import GNMPolicy, oracle_goal_index, with_goal
from ..policy.model import to_input


def with_chain_goals(ep, advance_m: float, ahead: int = 0):
    """The episode with each frame's view stacked with the goal a chain would show it (``images [T, 3, H, W, 6]``);
    ``ahead = 1``: the goal after that one (the last goal stays the last). The views are ``images[..., :3]``, so an
    episode paired already can be paired again."""
    if ep.goal_images is None or ep.goal_s is None:
        raise ValueError("a goal-conditioned policy is calibrated on episodes with goal chains (collect --goals)")
    idx = np.minimum(oracle_goal_index(ep.goal_s, ep.progress(), advance_m) + ahead, len(ep.goal_s) - 1)
    return replace(ep, images=with_goal(ep.images[..., :3], ep.goal_images[idx]))


def goal_switch_ticks(ep, advance_m: float) -> np.ndarray:
    """``[T]`` bool: the frames whose chain goal differs from the frame before's (the onset channel's level restarts
    there: the score's level moves with the goal)."""
    idx = oracle_goal_index(ep.goal_s, ep.progress(), advance_m)
    return np.r_[False, np.diff(idx) != 0]


def chain_distances(model: GNMPolicy, ep, advance_m: float) -> np.ndarray:
    """What the goal check reads on each frame of a nominal episode ``[T]`` (m): the nearer of the distance head's
    readings of the chain's current goal and the next one."""
    return np.minimum(goal_distances(model, with_chain_goals(ep, advance_m).images),
                      goal_distances(model, with_chain_goals(ep, advance_m, ahead=1).images))


@torch.no_grad()
def goal_distances(model: GNMPolicy, paired_images: np.ndarray, batch: int = 256) -> np.ndarray:
    """The distance head's reading (m) of every frame of one episode ``[T]``, its context carried from the first
    frame as deployed."""
    out, state = [], None
    for i in range(0, len(paired_images), batch):
        x = to_input(paired_images[i : i + batch])[None]
        o, _, _, state = model(x, state)
        out.append(model.distance_m(o[0]))  # as the step reads it
    return np.concatenate(out)


def sustained_max(d: np.ndarray, run: int) -> float:
    """The largest value ``d`` holds for ``run`` consecutive ticks (the largest sliding-window minimum)."""
    if len(d) < run:
        return float(d.min()) if len(d) else -math.inf
    return float(np.lib.stride_tricks.sliding_window_view(d, run).min(1).max())


def fit_goal_check(series: list[np.ndarray], fit_idx, hold_idx, alpha: float, run: int) -> dict:
    """band.json's ``goal`` entry from per-episode distance readings."""
    fit = np.sort([sustained_max(series[i], run) for i in fit_idx])
    n = len(fit)
    k = min(n, int(math.ceil((n + 1) * (1 - alpha))))
    bound = float(fit[k - 1]) if n else math.inf
    held = [sustained_max(series[i], run) for i in hold_idx]
    all_d = np.concatenate(series)
    return {"bound_m": bound, "alpha": alpha, "run": run, "fit_episodes": int(n),
            "heldout_false_alarm_rate": float(np.mean([h > bound for h in held])) if held else None,
            "nominal_p50_m": float(np.median(all_d)), "nominal_p95_m": float(np.quantile(all_d, 0.95))}
