"""The model an architecture names (`PolicyConfig.arch`): the path follower or the goal-conditioned policy."""

from __future__ import annotations

from .config import PolicyConfig
from .gnm import GNMPolicy
from .model import VIBPolicy


def build_policy(cfg: PolicyConfig) -> VIBPolicy:
    """`VIBPolicy` for ``dec`` / ``inet``, `GNMPolicy` for ``gnm``."""
    if cfg.arch == "gnm":
        return GNMPolicy(cfg)
    return VIBPolicy(cfg)
