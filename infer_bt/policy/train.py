"""Training a VIB policy by behaviour cloning: loss = MSE(action) + β·KL[q(z|o) ‖ N(0, I)]."""

from __future__ import annotations

import io
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .. import __version__
from ..data.episodes import iter_episodes, manifest_digest, read_manifest
from ..output_files import write_atomic
from .architectures import build_policy
from .config import PolicyConfig, TrainConfig
from .model import VIBPolicy, kl_divergence, to_input


class Frames:
    """All frames of a dataset in memory, with episode boundaries (for sequence windows)."""

    def __init__(self, root: str | Path):
        images, actions, depths, starts, lengths = [], [], [], [], []
        n = 0
        for ep in iter_episodes(root):
            images.append(ep.images)
            actions.append(ep.label)
            depths.append(ep.inv_depth)
            starts.append(n)
            lengths.append(len(ep))
            n += len(ep)
        if not images:
            raise ValueError(f"{root}: the dataset has no episodes")
        self.images = np.concatenate(images)
        self.actions = np.concatenate(actions).astype(np.float32)
        self.starts = np.array(starts)
        self.lengths = np.array(lengths)
        # proximity labels, when every episode has them (collections since 0.6)
        self.inv_depth = np.concatenate(depths).astype(np.float32) if all(d is not None for d in depths) else None

    def windows(self, episodes: np.ndarray, seq_len: int) -> np.ndarray:
        """Start indices of every full window of ``seq_len`` inside the given episodes."""
        out = [self.starts[e] + np.arange(max(0, self.lengths[e] - seq_len + 1)) for e in episodes]
        return np.concatenate(out) if out else np.zeros(0, int)


def optimiser_step(loss: torch.Tensor, model: torch.nn.Module, opt: torch.optim.Optimizer, sched) -> None:
    """One gradient step on ``loss``: gradients clipped to norm 5, then the optimiser and its schedule step."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
    opt.step()
    sched.step()


def normalise(actions: np.ndarray, cfg: PolicyConfig) -> np.ndarray:
    return actions / np.array([cfg.v_scale, cfg.omega_scale], np.float32)


def vib_loss(model: VIBPolicy, images: torch.Tensor, target: torch.Tensor, sample: bool = True,
             inv_depth: torch.Tensor | None = None):
    """(total, bc, kl, depth) for a batch ``[B, T, ...]``; the KL is summed over K and averaged over frames; depth is
    the auxiliary proximity loss (mean squared error of the per-cell inverse depth; 0 without a depth head)."""
    if model.depth_head is not None and inv_depth is not None:
        pred, mu, logvar, _, depth = model(images, sample=sample, with_depth=True)
        aux = (depth - inv_depth).pow(2).mean()
    else:
        pred, mu, logvar, _ = model(images, sample=sample)
        aux = torch.zeros(())
    bc = (pred - target).pow(2).sum(-1).mean()
    kl = kl_divergence(mu, logvar).mean()
    return bc + model.cfg.beta * kl + model.cfg.depth_weight * aux, bc, kl, aux


def train(
    data: str | Path,
    cfg: PolicyConfig,
    tcfg: TrainConfig,
    seed: int = 0,
    on_step: Callable[[dict], None] | None = None,
) -> tuple[VIBPolicy, dict]:
    """Train on the dataset at ``data``; deterministic for a seed on a fixed thread count.

    Returns the model and a metrics dict (per-epoch losses, validation action error in m/s and rad/s).
    """
    torch.manual_seed(seed)
    torch.set_num_threads(tcfg.threads)
    rng = np.random.default_rng(seed)
    frames = Frames(data)
    rig = read_manifest(data)["config"]["rig"]  # the model is for the cameras its data came from
    cfg.take_rig(rig)
    n_ep = len(frames.lengths)
    n_val = max(1, int(round(n_ep * tcfg.val_fraction))) if n_ep > 1 else 0
    val_eps, train_eps = np.arange(n_ep - n_val, n_ep), np.arange(n_ep - n_val)
    seq = cfg.seq_len if cfg.arch == "dec" else 1
    batch = tcfg.batch if cfg.arch == "dec" else tcfg.batch * cfg.seq_len
    starts = frames.windows(train_eps, seq)
    if len(starts) == 0:
        raise ValueError(f"{data}: episodes are shorter than seq_len={seq}")
    targets = torch.from_numpy(normalise(frames.actions, cfg))
    if cfg.depth_weight > 0 and frames.inv_depth is None:
        raise ValueError(f"{data}: depth_weight > 0 needs inv_depth labels; collect the data again with this version")
    depth_targets = torch.from_numpy(frames.inv_depth) if cfg.depth_weight > 0 else None
    model = VIBPolicy(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    # an epoch shows each frame about once (windows overlap, so there are ~seq_len times more of them)
    steps_per_epoch = max(1, len(frames.actions) * (n_ep - n_val) // max(n_ep, 1) // (batch * seq))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, tcfg.lr, total_steps=tcfg.epochs * steps_per_epoch, pct_start=0.15)
    offsets = np.arange(seq)
    history = []
    t0 = time.perf_counter()
    for epoch in range(tcfg.epochs):
        model.train()
        order = rng.permutation(starts)
        sums = np.zeros(4)
        for i in range(steps_per_epoch):
            idx = order[i * batch : (i + 1) * batch][:, None] + offsets  # [B, T]
            x = to_input(frames.images[idx])
            loss, bc, kl, aux = vib_loss(model, x, targets[idx], inv_depth=None if depth_targets is None else depth_targets[idx])
            optimiser_step(loss, model, opt, sched)
            sums += [loss.item(), bc.item(), kl.item(), aux.item()]
            if on_step:
                on_step({"epoch": epoch, "step": i, "steps": steps_per_epoch, "loss": loss.item(), "bc": bc.item(), "kl": kl.item(),
                         **({"depth": aux.item()} if depth_targets is not None else {})})
        val = evaluate(model, frames, val_eps) if n_val else {}
        history.append({"epoch": epoch, "loss": sums[0] / steps_per_epoch, "bc": sums[1] / steps_per_epoch,
                        "kl": sums[2] / steps_per_epoch, **({"depth": sums[3] / steps_per_epoch} if depth_targets is not None else {}),
                        **val})
        if on_step:
            on_step({"epoch_done": epoch, **history[-1]})
        if tcfg.max_minutes and (time.perf_counter() - t0) / 60 > tcfg.max_minutes:
            break
    metrics = {"history": history, "train_minutes": (time.perf_counter() - t0) / 60, "frames": int(len(frames.actions))}
    return model, metrics


@torch.no_grad()
def evaluate(model: VIBPolicy, frames: Frames, episodes: np.ndarray) -> dict:
    """Mean absolute action error on whole episodes (state carried through each), and the mean KL."""
    model.eval()
    err, kls, n = np.zeros(2), 0.0, 0
    scale = np.array([model.cfg.v_scale, model.cfg.omega_scale])
    for e in episodes:
        s, L = frames.starts[e], frames.lengths[e]
        x = to_input(frames.images[s : s + L][None])
        pred, mu, logvar, _ = model(x)
        err += np.abs(pred[0].numpy() * scale - frames.actions[s : s + L]).sum(0)
        kls += kl_divergence(mu, logvar).sum().item()
        n += L
    return {"val_v_mae": float(err[0] / n), "val_omega_mae": float(err[1] / n), "val_kl": kls / n}


def save_checkpoint(path: str | Path, model: VIBPolicy, data: str | Path, tcfg: TrainConfig, seed: int, metrics: dict) -> None:
    """A checkpoint carries its model config, what data trained it, the code version and the metrics."""
    manifest = read_manifest(data)
    ckpt = {
        "config": model.cfg.to_dict(),
        "state_dict": model.state_dict(),
        "data": {"path": str(data), "digest": manifest_digest(manifest), "counts": manifest["counts"]},
        "train": asdict(tcfg),
        "seed": seed,
        "code_version": __version__,
        "metrics": metrics,
    }
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    write_atomic(path, buf.getvalue())


def load_checkpoint(path: str | Path) -> tuple[VIBPolicy, dict]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = build_policy(PolicyConfig.from_dict(ckpt["config"]))
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    return model, ckpt
