"""Training the proximity net (`ood.proximity.ProximityNet`) on simulated frames with placed static objects."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from .. import __version__
from ..data.collect import episode_world
from ..ood.proximity import CELL, ProximityConfig, ProximityNet
from ..output_files import write_atomic
from ..sim.expert import Expert
from ..sim.render import CameraRig
from ..sim.robot import SimRobot, pooled_inverse_depth
from ..sim.world import INF_SPLIT, Kind

# -- training data ---------------------------------------------------------------------------------------------


def style_palette(style) -> np.ndarray:
    """The style's non-pedestrian colours ``[K, 3]``: what placed objects are painted in (most of the time)."""
    return np.array([style.trunk, style.pillar, *style.walls, *style.clutter, style.hedge, style.bench], float)


def place_objects(world, pose: np.ndarray, rng: np.random.Generator, palette: np.ndarray,
                  distance_m: tuple[float, float]) -> None:
    """Drop 1-3 random static objects (cylinders and boxes, in the palette's colours jittered, or random ones) at
    ``distance_m`` from the robot within ±95° of its heading (undo with ``world.mark()`` / ``world.restore()``)."""
    for _ in range(int(rng.integers(1, 4))):
        bearing, r = np.radians(rng.uniform(-95, 95)), rng.uniform(*distance_m)
        c = pose[:2] + r * np.array([np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)])
        colour = (np.clip(palette[rng.integers(len(palette))] * rng.uniform(0.7, 1.3), 0, 255)
                  if rng.random() < 0.8 else rng.uniform(0, 255, 3))
        colour = tuple(float(v) for v in colour)
        if rng.random() < 0.6:
            world.add_cylinders(c, rng.uniform(0.04, 0.25), (0.0, rng.uniform(0.4, 5.0)), (colour,) * 3,
                                (INF_SPLIT, INF_SPLIT), Kind.CLUTTER)
        else:
            world.add_box(c[0], c[1], rng.uniform(0.2, 1.0), rng.uniform(0.2, 1.0), rng.uniform(0, np.pi),
                          rng.uniform(0.3, 2.0), colour)


def depth_frames(episodes: int, seed: int, first_index: int, stream: int, pose_of: Callable, distance_m: tuple[float, float],
                 cap: float = 2.0, steps: int = 160, every: int = 4, length_m: float = 40.0, rig=None,
                 on_progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames with inverse-depth labels (capped at ``cap``) round expert drives in training-split worlds (episode
    indices from ``first_index``): every ``every`` ticks, ``pose_of(robot, rng)`` picks a pose (None: skip), and it
    is rendered as it is and with 1-3 random static objects ``distance_m`` away. Deterministic for a seed.

    Returns:
        (images ``uint8 [N, 3, H, W, 3]``, inverse depth per cell ``float16 [N, 3, h, w]``).
    """
    images, labels = [], []
    for e in range(episodes):
        spec, wseed = episode_world(seed, "train", first_index + e, None, length_m, 12.0)
        robot = SimRobot(spec, seed=wseed, rig=rig or CameraRig())
        world = robot.world
        expert = Expert(world.route)
        rng = np.random.default_rng([wseed, stream])
        palette = style_palette(world.style)
        for tick in range(steps):
            pose = pose_of(robot, rng) if tick >= 10 and tick % every == 0 else None
            if pose is not None:
                dynamic = robot.crowd.dynamic(pose[:2])
                for placed in (False, True):
                    mark = world.mark()
                    if placed:
                        place_objects(world, pose, rng, palette, distance_m)
                    im, depth = robot.renderer.render_with_depth(pose, dynamic)
                    images.append(im)
                    labels.append(pooled_inverse_depth(depth, CELL, cap))
                    world.restore(mark)
            robot.command(*expert.act(robot.pose, robot.pedestrian_states()))
        if on_progress:
            on_progress(e + 1, episodes)
    return np.stack(images), np.stack(labels)


def proximity_frames(episodes: int, seed: int = 0, steps: int = 160, every: int = 4, length_m: float = 40.0,
                     rig=None, on_progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frames with inverse-depth labels along expert drives in training-split worlds: at each sampled pose one
    nominal frame and one with 1-3 random static objects 0.35-3 m around the robot (deterministic for a seed)."""
    return depth_frames(episodes, seed, 10_000, 77, lambda robot, rng: robot.pose.copy(), (0.35, 3.0), 2.0, steps,
                        every, length_m, rig, on_progress)


# -- training --------------------------------------------------------------------------------------------------


def colour_jitter(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Per-image channel gains (0.6-1.4), a brightness offset (±0.15) and, for half the images, a channel shuffle."""
    n = x.shape[0]
    gain = torch.empty(n, 3, 1, 1).uniform_(0.6, 1.4, generator=gen)
    offset = torch.empty(n, 1, 1, 1).uniform_(-0.15, 0.15, generator=gen)
    x = (x * gain + offset).clamp(0, 1)
    shuffle = torch.rand(n, generator=gen) < 0.5
    if shuffle.any():
        x[shuffle] = x[shuffle][:, torch.randperm(3, generator=gen)]
    return x


def train_proximity(images: np.ndarray, labels: np.ndarray, cfg: ProximityConfig | None = None, epochs: int = 16,
                    seed: int = 0, batch: int = 256, lr: float = 2e-3, threads: int = 2, val_frames: int = 1300,
                    on_epoch: Callable[[dict], None] | None = None) -> tuple[ProximityNet, dict]:
    """Mean-squared error on the per-cell inverse depth, one camera image per sample, colour-jittered; one-cycle
    learning rate. Deterministic for a seed and thread count. Returns the net and its metrics (validation MSE and
    correlation on held-out frames)."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    cfg = cfg or ProximityConfig()
    net = ProximityNet(cfg)
    x = torch.from_numpy(np.ascontiguousarray(images)).flatten(0, 1)  # [N·3, H, W, 3] uint8
    y = torch.from_numpy(labels.astype(np.float32)).flatten(0, 1).clamp(max=cfg.cap)
    n_val = min(val_frames * 3, len(x) // 5)
    order = torch.randperm(len(x), generator=gen)
    val, fit = order[:n_val], order[n_val:]
    steps = epochs * ((len(fit) + batch - 1) // batch)
    opt = torch.optim.Adam(net.parameters(), lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, lr, total_steps=max(steps, 1))

    def prep(idx: torch.Tensor) -> torch.Tensor:
        return x[idx].permute(0, 3, 1, 2).float().div_(255.0)

    metrics: dict = {"epochs": epochs, "frames": len(images), "seed": seed, "history": []}
    t0 = time.time()
    for epoch in range(epochs):
        net.train()
        total = 0.0
        for i in range(0, len(fit), batch):
            idx = fit[i : i + batch]
            loss = F.mse_loss(net(colour_jitter(prep(idx), gen)), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
        fit = fit[torch.randperm(len(fit), generator=gen)]
        net.eval()
        with torch.no_grad():
            pred = torch.cat([net(prep(val[i : i + 1024])) for i in range(0, len(val), 1024)])
        row = {"epoch": epoch + 1, "train_mse": total / max(len(fit), 1), "val_mse": float(F.mse_loss(pred, y[val])),
               "val_corr": float(np.corrcoef(pred.numpy().ravel(), y[val].numpy().ravel())[0, 1])}
        metrics["history"].append(row)
        if on_epoch:
            on_epoch(row)
    metrics.update(metrics["history"][-1] if metrics["history"] else {})
    metrics["train_minutes"] = (time.time() - t0) / 60
    return net.eval(), metrics


def save_proximity(path: str | Path, net: ProximityNet, metrics: dict, data: dict) -> None:
    """A checkpoint that carries its config, how its data was made, the code version and the metrics."""
    buf = io.BytesIO()
    torch.save({"config": net.cfg.to_dict(), "state_dict": net.state_dict(), "data": data, "metrics": metrics,
                "code_version": __version__}, buf)
    write_atomic(Path(path), buf.getvalue())
