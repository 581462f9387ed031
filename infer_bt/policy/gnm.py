"""`GNMPolicy`: an image-goal-conditioned VIB policy, after GNM (Shah et al., 2023).

GNM reads a short context of past frames and a goal image through CNN encoders and an MLP head, and predicts the
action and the temporal distance to the goal. Here each camera's view and the goal's view of that camera go through
one shared CNN (a Siamese pair) with a coarser last feature map than ``dec``'s (four stride-2 blocks: 3×4 cells
per camera at 48×64, against 6×8); the feature map is the view's features stacked with their absolute difference
from the goal's, ``[f(view), |f(view) − f(goal)|]``: the absolute difference gives the distance head the size of
the mismatch directly, which a linear head cannot take from a signed difference or from the two images stacked. The
bottleneck q(z | view, goal) sits on that feature map, so the detectors read it exactly as they read ``dec``'s, and
its KL rises for a goal that does not go with the view as well as for a view unlike the training data. The MLP
head reads z with the latents of the ``context`` frames before it (the state carried between ticks) and outputs
(v, ω, distance): the distance in units of ``goal_horizon_m``.

The input is 6 channels per camera (the view, then its goal view: `with_goal`), so everything that hands a policy
its frames — the step, calibration, the benchmark — hands the gnm the view and the goal together.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .config import PolicyConfig
from .model import VIBPolicy, conv_blocks

DISTANCE = 2  # index of the distance head's output in the decoder's output
GNM_CHANNELS = (16, 32, 32, 32)  # four stride-2 blocks: 3×4 cells per camera at 48×64 (dec: three, 6×8)


class GoalEncoder(nn.Module):
    """``[B, 3, 6, H, W]`` (each camera's view and goal view) → ``[B, 3, 2C, h, w]``: the view's last feature map and
    its difference from the goal's, through one shared CNN (the Grad-CAM target, as `Encoder`'s map is)."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.net = conv_blocks(cfg.channels)

    def features(self, images: torch.Tensor) -> torch.Tensor:
        """``[N, 3, 3, H, W]`` views (or goal views) → their last feature maps ``[N, 3, C, h, w]``."""
        fm = self.net(images.flatten(0, 1))
        return fm.view(*images.shape[:2], *fm.shape[1:])

    @staticmethod
    def fuse(view: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The feature map the bottleneck reads: ``[f(view), |f(view) − f(goal)|]`` stacked on the channels
        (``[..., C, h, w]``; the goal's maps broadcast over the views')."""
        return torch.cat([view, (view - goal).abs()], -3)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.fuse(self.features(images[:, :, :3]), self.features(images[:, :, 3:]))


class GNMPolicy(VIBPolicy):
    """``images [B, T, 3, 6, H, W]`` (each camera's view and goal view, float in [0, 1]) → outputs ``[B, T, 3]``
    (v, ω normalised, distance / goal_horizon_m), μ, logvar, and the context state ``[B, context, K]``."""

    goal_conditioned = True

    def __init__(self, cfg: PolicyConfig):
        nn.Module.__init__(self)
        if cfg.bottleneck != "fused":
            raise ValueError("gnm: only the fused bottleneck is supported")
        self.cfg = cfg
        self.encoder = GoalEncoder(cfg)
        with torch.no_grad():
            fm = self.encoder(torch.zeros(1, cfg.cameras, 6, *cfg.image))
        self.fm_shape = tuple(fm.shape[2:])
        self.latent = cfg.latent
        self.head = nn.Sequential(nn.Flatten(1), nn.Linear(fm[0].numel(), 2 * cfg.latent))
        self.gru = None
        self.decoder = nn.Sequential(nn.Linear((cfg.context + 1) * cfg.latent, cfg.hidden), nn.ELU(),
                                     nn.Linear(cfg.hidden, cfg.hidden), nn.ELU(), nn.Linear(cfg.hidden, 3))
        self.depth_head = None

    def decode(self, z: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``z [B, T, K]`` and the previous ``context`` latents ``[B, c, K]`` (None: zeros, as after a reset) →
        outputs ``[B, T, 3]`` and the last ``context`` latents."""
        b, t, k = z.shape
        c = self.cfg.context
        past = state if state is not None else z.new_zeros(b, c, k)
        seq = torch.cat([past, z], dim=1)  # [B, c + T, K]
        windows = seq.unfold(1, c + 1, 1)  # [B, T, K, c + 1]: frame t with the c before it
        out = self.decoder(windows.transpose(2, 3).flatten(2))
        return out, seq[:, -c:] if c > 0 else None

    def forward(self, images: torch.Tensor, state: torch.Tensor | None = None, sample: bool = False,
                with_depth: bool = False):
        if with_depth:
            raise ValueError("gnm has no depth head")
        b, t = images.shape[:2]
        return self._from_features(self.encoder(images.flatten(0, 1)), b, t, state, sample)

    def forward_goal(self, views: torch.Tensor, goals: torch.Tensor, state: torch.Tensor | None = None,
                     sample: bool = False):
        """`forward` for windows that share one goal: views ``[B, T, 3, 3, H, W]``, goals ``[B, 3, 3, H, W]`` (each
        goal's features computed once for its T frames: what training runs)."""
        b, t = views.shape[:2]
        enc = self.encoder
        f = enc.features(views.flatten(0, 1))
        view = f.view(b, t, *f.shape[1:])
        goal = enc.features(goals)[:, None]
        return self._from_features(enc.fuse(view, goal).flatten(0, 1), b, t, state, sample)

    def distance_m(self, out: torch.Tensor):
        """The distance head's reading in metres (never below 0) from outputs ``[..., T, 3]``: a float for one
        tick's ``[1, 1, 3]``, else an array ``[..., T]``."""
        d = np.maximum(out[..., DISTANCE].detach().numpy(), 0.0) * self.cfg.goal_horizon_m
        return float(d.reshape(-1)[0]) if d.size == 1 else d

    def _from_features(self, fm: torch.Tensor, b: int, t: int, state: torch.Tensor | None, sample: bool):
        mu, logvar = self.bottleneck(fm)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if sample else mu
        out, state = self.decode(z.view(b, t, -1), state)
        return out, mu.view(b, t, -1), logvar.view(b, t, -1), state


def with_goal(images, goals):
    """Views uint8 ``[..., 3, H, W, 3]`` and goal views of the same (or a broadcastable) shape → the 6-channel input
    ``[..., 3, H, W, 6]`` (each camera's view, then its goal view), what `to_input` turns into the encoder's input."""
    images = np.asarray(images)
    return np.concatenate([images, np.broadcast_to(np.asarray(goals), images.shape)], axis=-1)


def oracle_goal_index(goal_s, s, advance_m: float):
    """Which goal of a chain at route progress ``goal_s`` is current at progress ``s`` (scalar or array), for a chain
    that moves on within ``advance_m``: the first goal more than ``advance_m`` ahead (the last at the end). Used to
    pair recorded frames with the goal a chain would show them (training's validation, calibration)."""
    idx = np.searchsorted(np.asarray(goal_s, float), np.asarray(s, float) + advance_m, side="right")
    return np.minimum(idx, len(goal_s) - 1)
