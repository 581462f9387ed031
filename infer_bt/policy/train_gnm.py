"""Training the goal-conditioned `GNMPolicy` on demonstrations with goal chains (`collect --goals`).

Each training window is T frames of one episode with one goal view, GNM style: a view of the same route taken
0.3 m to ``goal_horizon_m`` ahead of the window's first frame, labelled with each frame's distance to it; or, for a
``goal_negatives`` share of windows, a view from another route, labelled far (1) and with no action loss. The loss
is MSE(action) + distance_weight · MSE(distance) + β · KL[q(z | view, goal) ‖ N(0, I)].
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np
import torch

from ..data.episodes import iter_episodes, read_manifest
from .config import PolicyConfig, TrainConfig
from .gnm import DISTANCE, GNMPolicy, oracle_goal_index, with_goal
from .model import kl_divergence, to_input
from .train import normalise, optimiser_step

WINDOW = 8  # frames per training window: the first few with a partial context, as after a reset


class GoalFrames:
    """Every frame of a dataset with goal chains, in memory, with episode boundaries and each episode's chain."""

    def __init__(self, root):
        images, actions, s, starts, lengths, self.goal_images, self.goal_s = [], [], [], [], [], [], []
        n = 0
        for ep in iter_episodes(root):
            if ep.goal_images is None or ep.goal_s is None:
                raise ValueError(f"{root}: episodes have no goal chains; collect them with --goals")
            images.append(ep.images)
            actions.append(ep.label)
            s.append(ep.progress())
            starts.append(n)
            lengths.append(len(ep))
            self.goal_images.append(ep.goal_images)
            self.goal_s.append(ep.goal_s.astype(float))
            n += len(ep)
        if not images:
            raise ValueError(f"{root}: the dataset has no episodes")
        self.images = np.concatenate(images)
        self.actions = np.concatenate(actions).astype(np.float32)
        self.s = np.concatenate(s).astype(float)
        self.starts, self.lengths = np.array(starts), np.array(lengths)

    def windows(self, episodes: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
        """(start index, episode) of every full window of ``length`` inside the given episodes."""
        st, ep = [], []
        for e in episodes:
            k = np.arange(max(0, self.lengths[e] - length + 1))
            st.append(self.starts[e] + k)
            ep.append(np.full(len(k), e))
        return (np.concatenate(st), np.concatenate(ep)) if st else (np.zeros(0, int), np.zeros(0, int))

    def oracle_goals(self, e: int, advance_m: float) -> np.ndarray:
        """The goal view a chain shows each frame of episode ``e`` ``[T, 3, H, W, 3]``."""
        a, n = self.starts[e], self.lengths[e]
        return self.goal_images[e][oracle_goal_index(self.goal_s[e], self.s[a : a + n], advance_m)]


def sample_batch(frames: GoalFrames, starts: np.ndarray, eps: np.ndarray, cfg: PolicyConfig, rng: np.random.Generator,
                 pool: np.ndarray):
    """Inputs (views ``[B, T, 3, 3, H, W]``, goal views ``[B, 3, 3, H, W]``), normalised action targets
    ``[B, T, 2]``, distance labels ``[B, T]`` and the action-loss mask ``[B]`` (0 for a goal from another route);
    ``pool``: the episodes negatives come from."""
    idx = starts[:, None] + np.arange(WINDOW)
    goals, dist, mask = [], np.empty((len(starts), WINDOW)), np.ones(len(starts), np.float32)
    for b, (i0, e) in enumerate(zip(starts, eps)):
        if rng.random() < cfg.goal_negatives and len(pool) > 1:
            other = int(rng.choice(pool[pool != e]))
            goals.append(frames.goal_images[other][rng.integers(len(frames.goal_s[other]))])
            dist[b], mask[b] = 1.0, 0.0
            continue
        ahead = frames.goal_s[e] - frames.s[i0]
        ok = np.flatnonzero((ahead >= 0.3) & (ahead <= cfg.goal_horizon_m))
        g = int(rng.choice(ok)) if len(ok) else len(ahead) - 1
        goals.append(frames.goal_images[e][g])
        dist[b] = np.clip((frames.goal_s[e][g] - frames.s[idx[b]]) / cfg.goal_horizon_m, 0.0, 1.0)
    target = torch.from_numpy(normalise(frames.actions[idx], cfg))
    return ((to_input(frames.images[idx]), to_input(np.stack(goals))), target,
            torch.from_numpy(dist.astype(np.float32)), torch.from_numpy(mask))


def gnm_loss(model: GNMPolicy, x, target, dist, mask, sample: bool = True):
    """(total, bc, distance, kl) for one batch; ``x`` is (views ``[B, T, 3, 3, H, W]``, goals ``[B, 3, 3, H, W]``)."""
    out, mu, logvar, _ = model.forward_goal(*x, sample=sample)
    bc = ((out[..., :2] - target).pow(2).sum(-1).mean(1) * mask).sum() / mask.sum().clamp(min=1.0)
    d = (out[..., DISTANCE] - dist).pow(2).mean()
    kl = kl_divergence(mu, logvar).mean()
    cfg = model.cfg
    return bc + cfg.distance_weight * d + cfg.beta * kl, bc, d, kl


def train_gnm(data, cfg: PolicyConfig, tcfg: TrainConfig, seed: int = 0,
              on_step: Callable[[dict], None] | None = None) -> tuple[GNMPolicy, dict]:
    """Train a `GNMPolicy` on the dataset at ``data`` (episodes with goal chains); deterministic for a seed on a
    fixed thread count. Returns the model and its metrics (per-epoch losses, validation errors)."""
    torch.manual_seed(seed)
    torch.set_num_threads(tcfg.threads)
    rng = np.random.default_rng(seed)
    frames = GoalFrames(data)
    manifest = read_manifest(data)
    rig = manifest["config"]["rig"]
    cfg.take_rig(rig)
    cfg.goals_every_m = float(manifest["config"].get("goals_every_m", cfg.goals_every_m))
    n_ep = len(frames.lengths)
    n_val = max(1, int(round(n_ep * tcfg.val_fraction))) if n_ep > 1 else 0
    val_eps, train_eps = np.arange(n_ep - n_val, n_ep), np.arange(n_ep - n_val)
    starts, eps = frames.windows(train_eps, WINDOW)
    if len(starts) == 0:
        raise ValueError(f"{data}: episodes are shorter than {WINDOW} frames")
    model = GNMPolicy(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    steps_per_epoch = max(1, int(frames.lengths[train_eps].sum()) // (tcfg.batch * WINDOW))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, tcfg.lr, total_steps=tcfg.epochs * steps_per_epoch, pct_start=0.15)
    history = []
    t0 = time.perf_counter()
    for epoch in range(tcfg.epochs):
        model.train()
        order = rng.permutation(len(starts))
        sums = np.zeros(4)
        for i in range(steps_per_epoch):
            pick = order[i * tcfg.batch : (i + 1) * tcfg.batch]
            x, target, dist, mask = sample_batch(frames, starts[pick], eps[pick], cfg, rng, train_eps)
            loss, bc, d, kl = gnm_loss(model, x, target, dist, mask)
            optimiser_step(loss, model, opt, sched)
            sums += [loss.item(), bc.item(), d.item(), kl.item()]
            if on_step:
                on_step({"epoch": epoch, "step": i, "steps": steps_per_epoch, "loss": loss.item(), "bc": bc.item(),
                         "distance": d.item(), "kl": kl.item()})
        val = evaluate_gnm(model, frames, val_eps, np.random.default_rng([seed, 1])) if n_val else {}
        history.append({"epoch": epoch, "loss": sums[0] / steps_per_epoch, "bc": sums[1] / steps_per_epoch,
                        "distance": sums[2] / steps_per_epoch, "kl": sums[3] / steps_per_epoch, **val})
        if on_step:
            on_step({"epoch_done": epoch, **history[-1]})
        if tcfg.max_minutes and (time.perf_counter() - t0) / 60 > tcfg.max_minutes:
            break
    return model, {"history": history, "train_minutes": (time.perf_counter() - t0) / 60, "frames": int(len(frames.s))}


@torch.no_grad()
def evaluate_gnm(model: GNMPolicy, frames: GoalFrames, episodes: np.ndarray, rng: np.random.Generator) -> dict:
    """On whole validation episodes, each frame paired with the goal a chain would show it: the action error (m/s,
    rad/s), the distance error (m) and the mean KL; and the distance read for goals from other routes (m)."""
    model.eval()
    cfg = model.cfg
    scale = np.array([cfg.v_scale, cfg.omega_scale])
    err, derr, kls, far, n = np.zeros(2), 0.0, 0.0, 0.0, 0
    for e in episodes:
        a, L = frames.starts[e], frames.lengths[e]
        goals = frames.oracle_goals(e, cfg.advance_m)
        gi = oracle_goal_index(frames.goal_s[e], frames.s[a : a + L], cfg.advance_m)
        true_d = np.clip(frames.goal_s[e][gi] - frames.s[a : a + L], 0.0, cfg.goal_horizon_m)
        out, mu, logvar, _ = model(to_input(with_goal(frames.images[a : a + L], goals))[None])
        o = out[0].numpy()
        err += np.abs(o[:, :2] * scale - frames.actions[a : a + L]).sum(0)
        derr += np.abs(o[:, DISTANCE] * cfg.goal_horizon_m - true_d).sum()
        kls += kl_divergence(mu, logvar).sum().item()
        others = [x for x in range(len(frames.lengths)) if x != e]
        if others:
            o2 = int(rng.choice(others))
            wrong = frames.goal_images[o2][rng.integers(len(frames.goal_s[o2]))]
            far += float(model(to_input(with_goal(frames.images[a : a + L], wrong))[None])[0][0, :, DISTANCE].sum())
        n += L
    return {"val_v_mae": float(err[0] / n), "val_omega_mae": float(err[1] / n),
            "val_distance_mae_m": derr / n, "val_kl": kls / n, "val_other_route_distance_m": far / n * cfg.goal_horizon_m}
