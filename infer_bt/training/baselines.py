"""Training the paper's external baselines on the policy's demonstrations (`infer-bt train-baseline`).

Every net is trained on the same frames: every ``every``-th frame of the demonstration episodes, the last
``val_fraction`` of the episodes held out for the validation loss each epoch reports. The autoencoders learn one
camera at a time; RND and the flow read the three cameras of a frame together (RND with the expert's action,
normalised as the policy's outputs are). Results are deterministic for a fixed seed and thread count.
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from .. import __version__
from ..data.episodes import iter_episodes, manifest_digest, read_manifest
from ..ood.baselines.autoencoder import ConvAutoencoder
from ..ood.baselines.checkpoint import build_net, file_name
from ..ood.baselines.config import NET_OF, BaselineConfig
from ..ood.baselines.detectors import pool_cameras
from ..ood.baselines.flow import FlowModel
from ..ood.baselines.rnd import RND
from ..output_files import write_atomic
from ..policy.config import PolicyConfig
from ..policy.model import kl_divergence, to_input


@dataclass
class BaselineTraining:
    """How a baseline is trained: epochs, batch (frames), Adam's learning rate, the seed, which frames, threads."""

    epochs: int = 8
    batch: int = 64
    lr: float = 1e-3
    seed: int = 0
    every: int = 3
    val_fraction: float = 0.1
    threads: int = 1


def demonstration_frames(data: str | Path, every: int, action_scale: tuple[float, float] = (1.0, 1.5),
                         val_fraction: float = 0.1) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{"train": (images, actions), "val": …}``: every ``every``-th frame (uint8 ``[N, 3, H, W, 3]``) and its
    expert action divided by ``action_scale`` (the policy's v / ω scales), the last episodes held out."""
    eps = list(iter_episodes(data))
    if not eps:
        raise ValueError(f"{data}: no episodes")
    n_val = max(1, int(round(len(eps) * val_fraction))) if len(eps) > 1 else 0
    scale = np.asarray(action_scale, np.float32)
    out = {}
    for split, part in (("train", eps[: len(eps) - n_val]), ("val", eps[len(eps) - n_val :] or eps[-1:])):
        out[split] = (np.concatenate([e.images[::every] for e in part]),
                      np.concatenate([e.label[::every] for e in part]).astype(np.float32) / scale)
    return out


def _loss(net: torch.nn.Module, x: torch.Tensor, a: torch.Tensor, sample: bool) -> torch.Tensor:
    """The training loss of a batch ``x [B, 3, 3, h, w]`` (pooled cameras), ``a [B, 2]``."""
    if isinstance(net, ConvAutoencoder):
        cams = x.flatten(0, 1)
        recon, mu, logvar, _ = net(cams, sample=sample)
        if not net.variational:
            return F.mse_loss(recon, cams)
        rec = (recon - cams).pow(2).flatten(1).sum(1)
        return (rec + net.cfg.beta * kl_divergence(mu, logvar)).mean() / cams[0].numel()  # per pixel, comparable
    if isinstance(net, RND):
        return net(x, a).mean()
    assert isinstance(net, FlowModel)
    return net(x).mean() / net.cfg.flow_dims


def train_baseline(frames: dict, cfg: BaselineConfig, tcfg: BaselineTraining | None = None,
                   on_epoch: Callable[[dict], None] | None = None) -> tuple[torch.nn.Module, dict]:
    """Train ``cfg.net`` on `demonstration_frames`' output. Returns (the net, frozen and in eval mode, metrics: the
    loss on the validation frames and on up to 1024 training frames before training and after each epoch, and
    each epoch's mean batch loss)."""
    tcfg = tcfg or BaselineTraining()
    torch.set_num_threads(tcfg.threads)
    torch.manual_seed(tcfg.seed)
    rng = np.random.default_rng(tcfg.seed)
    net = build_net(cfg)
    x_tr = pool_cameras(to_input(frames["train"][0]), cfg.downsample)
    a_tr = torch.as_tensor(frames["train"][1])
    x_va = pool_cameras(to_input(frames["val"][0]), cfg.downsample)
    a_va = torch.as_tensor(frames["val"][1])
    if isinstance(net, FlowModel):
        with torch.no_grad():
            net.fit_pca(net.flat(x_tr))
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=tcfg.lr)

    probe = torch.as_tensor(rng.permutation(len(x_tr))[:1024])  # training frames the fit is measured on

    def eval_loss(x: torch.Tensor, a: torch.Tensor) -> float:
        net.eval()
        with torch.no_grad():
            losses = [float(_loss(net, x[i : i + 512], a[i : i + 512], False)) * len(x[i : i + 512])
                      for i in range(0, len(x), 512)]
        net.train()
        return sum(losses) / len(x)

    history = [eval_loss(x_va, a_va)]
    fit_hist = [eval_loss(x_tr[probe], a_tr[probe])]
    train_hist = []
    net.train()
    for epoch in range(tcfg.epochs):
        order = rng.permutation(len(x_tr))
        total = 0.0
        for i in range(0, len(order), tcfg.batch):
            idx = torch.as_tensor(order[i : i + tcfg.batch])
            loss = _loss(net, x_tr[idx], a_tr[idx], True)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        train_hist.append(total / len(order))
        history.append(eval_loss(x_va, a_va))
        fit_hist.append(eval_loss(x_tr[probe], a_tr[probe]))
        if on_epoch:
            on_epoch({"epoch": epoch + 1, "train_loss": train_hist[-1], "val_loss": history[-1]})
    for p in net.parameters():
        p.requires_grad_(False)
    metrics = {"val_loss": history, "fit_loss": fit_hist, "train_loss": train_hist, "frames": len(x_tr), "val_frames": len(x_va)}
    return net.eval(), metrics


def save_baseline(path: str | Path, net: torch.nn.Module, metrics: dict, data: str | Path,
                  tcfg: BaselineTraining) -> None:
    """A checkpoint that carries its config, the data that trained it, the training settings, the code version and
    the metrics; written atomically."""
    manifest = read_manifest(data)
    buf = io.BytesIO()
    torch.save({"config": net.cfg.to_dict(), "state_dict": net.state_dict(), "metrics": metrics,
                "data": {"path": str(data), "digest": manifest_digest(manifest), "counts": manifest["counts"]},
                "train": asdict(tcfg), "code_version": __version__}, buf)
    write_atomic(Path(path), buf.getvalue())


def train_into_folder(names: list[str], data: str | Path, folder: str | Path, tcfg: BaselineTraining,
                      on_epoch: Callable[[str, dict], None] | None = None) -> dict[str, tuple[Path, dict]]:
    """Train the nets the baselines ``names`` need (vae_r and vae_kl share one) on the demonstrations ``data`` and
    save each into the model ``folder`` (`checkpoint.file_name`), at the folder's policy's image size and action
    scales when it holds one. ``on_epoch(net, metrics)`` after each epoch. Returns, per net, its file and metrics."""
    folder = Path(folder)
    policy_cfg = PolicyConfig()
    if (folder / "policy.pt").is_file():  # RND's actions are normalised by the policy's scales
        from ..policy.train import load_checkpoint

        policy_cfg = load_checkpoint(folder / "policy.pt")[0].cfg
    frames = demonstration_frames(data, tcfg.every, (policy_cfg.v_scale, policy_cfg.omega_scale), tcfg.val_fraction)
    folder.mkdir(parents=True, exist_ok=True)
    written = {}
    for net_name in dict.fromkeys(NET_OF[n] for n in names):
        net, metrics = train_baseline(frames, BaselineConfig(net_name, image=tuple(policy_cfg.image)), tcfg,
                                      on_epoch=(lambda m, n=net_name: on_epoch(n, m)) if on_epoch else None)
        path = folder / file_name(net_name)
        save_baseline(path, net, metrics, data, tcfg)
        written[net_name] = (path, metrics)
    return written
