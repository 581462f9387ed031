"""Reading a baseline checkpoint: its config and weights, the net rebuilt from the config it carries."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from .autoencoder import ConvAutoencoder
from .config import BaselineConfig
from .flow import FlowModel
from .rnd import RND


def build_net(cfg: BaselineConfig) -> nn.Module:
    """The untrained net a config describes."""
    if cfg.net in ("ae", "vae"):
        return ConvAutoencoder(cfg)
    if cfg.net == "rnd":
        return RND(cfg)
    return FlowModel(cfg)


def load_net(path: str | Path) -> nn.Module:
    """A trained baseline net from its checkpoint (`training.baselines.save_baseline`), frozen and in eval mode."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    net = build_net(BaselineConfig.from_dict(ckpt["config"]))
    net.load_state_dict(ckpt["state_dict"])
    for p in net.parameters():
        p.requires_grad_(False)
    return net.eval()


def file_name(net: str) -> str:
    """Where a model folder keeps a baseline net."""
    return f"baseline_{net}.pt"
