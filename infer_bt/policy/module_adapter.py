"""Any torch policy behind the detectors: `ModulePolicy` wraps a module the project does not ship.

The detectors read a policy through a small surface (`ood.detector`): a pass that gives the last feature map
``[N, cams, C, h, w]`` and the tapped blocks pooled to its grid, a posterior (μ, log σ²) from that map, and the
action. `ModulePolicy` gives that surface for any ``nn.Module`` by forward hooks on the submodules named in
``taps``:

- the taps: each named submodule's output, a feature map ``[N, C, h, w]`` (or ``[N·cams, C, h, w]`` for a module
  that runs each camera as its own image; a map of the cameras side by side is cut into cameras by its columns).
  The last tap is the feature map (the Grad-CAM target); every tap is pooled to its grid for the patch Gaussians;
- the action: ``action(output)`` → ``[N, 2]`` (v m/s, ω rad/s); default the output itself;
- the posterior: ``posterior(output)`` → (μ, log σ²) ``[N, K]`` each, for a module that has one (a VIB, a VAE
  head): then ``vib_kl`` scores its KL, with Grad-CAM through the module's layers after the last tap (the module
  is run once more with that tap's output replaced by a leaf that takes the gradient). Without one, μ is the last
  tap's mean per channel and camera and log σ² is 0: what ``mahalanobis`` scores (Mahalanobis of the penultimate
  features), while ``vib_kl`` is not fitted (its "KL" would be a norm of those features).

``preprocess`` turns the cameras ``[N, cams, 3, H, W]`` (float in [0, 1]) into the module's input; the default
gives one camera's image ``[N, 3, H, W]``, or the cameras side by side ``[N, 3, H, cams·W]``. The module's weights
are its own: nothing here trains it. One pass serves one batch: the step after it reads that pass (a wrapped policy
steps each run of a lockstep batch alone, ``batchable = False``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F
from torch import nn

from ..sim.render import CameraRig
from .config import PolicyConfig


def side_by_side(x: torch.Tensor) -> torch.Tensor:
    """``[N, cams, 3, H, W]`` → ``[N, 3, H, cams·W]`` (one camera: its image)."""
    return x[:, 0] if x.shape[1] == 1 else torch.cat(list(x.unbind(1)), -1)


@dataclass
class _Pass:
    x: torch.Tensor  # the cameras it ran on
    fm: torch.Tensor  # the last tap per camera [N, cams, C, h, w]
    out: object  # the module's output


class ModulePolicy(nn.Module):
    """A torch module as a policy the detectors read.

    Args:
        module: the policy (eval mode is set; its weights are not changed).
        taps: names of its submodules (as ``module.named_modules()`` gives them) whose outputs the detectors read,
            the last one the feature map.
        preprocess: cameras ``[N, cams, 3, H, W]`` in [0, 1] → the module's input (default `side_by_side`).
        action: the module's output → ``[N, 2]`` (v m/s, ω rad/s) (default: the output).
        posterior: the module's output → (μ, log σ²) ``[N, K]``, when it has a posterior (then ``vib_kl`` applies).
        rig: the cameras it was trained on (default: one camera, 64×48, 90°).
    """

    goal_conditioned = False
    batchable = False  # `ood.batched_step` steps each run alone: one pass is cached at a time

    def __init__(self, module: nn.Module, taps: list[str], preprocess: Callable | None = None,
                 action: Callable | None = None, posterior: Callable | None = None, rig: CameraRig | None = None):
        super().__init__()
        if not taps:
            raise ValueError("ModulePolicy: name at least one tap (a submodule whose output is a feature map)")
        self.module = module.eval()
        named = dict(module.named_modules())
        missing = [t for t in taps if t not in named]
        if missing:
            have = ", ".join(n for n in named if n)[:400]
            raise ValueError(f"ModulePolicy: no submodule {missing[0]!r} to tap (the module has: {have})")
        rig = rig or CameraRig(cameras=1, fov_deg=90.0)
        self.tap_names = list(taps)
        self.preprocess = preprocess or side_by_side
        self.action_of = action or (lambda out: out)
        self.posterior_of = posterior
        self.has_posterior = posterior is not None
        self.cfg = PolicyConfig(arch="inet", image=(rig.height, rig.width), cameras=rig.cameras, fov_deg=rig.fov_deg,
                                camera_height_m=rig.height_m, v_scale=1.0, omega_scale=1.0)
        self.gru = None
        self.depth_head = None
        self._captured: dict[str, torch.Tensor] = {}
        self._substitute: torch.Tensor | None = None
        self._last: _Pass | None = None
        for name in self.tap_names:
            named[name].register_forward_hook(self._hook(name))
        self.encoder = _TapEncoder(self)
        with torch.no_grad():
            fm = self.encoder(torch.zeros(1, rig.cameras, 3, rig.height, rig.width))
            mu, _ = self.bottleneck(fm)
        self.fm_shape = tuple(fm.shape[2:])
        self.latent = int(mu.shape[1])

    def _hook(self, name: str):
        def hook(mod, inputs, output):
            if name == self.tap_names[-1] and self._substitute is not None:
                return self._substitute  # the gradient pass: the layers after the tap run on the given map
            self._captured[name] = output
            return None

        return hook

    def _per_camera(self, name: str, t: torch.Tensor, n: int) -> torch.Tensor:
        """A tap's output → ``[N·cams, C, h, w]``, cameras in order."""
        cams = self.cfg.cameras
        if not isinstance(t, torch.Tensor) or t.ndim != 4:
            raise ValueError(f"ModulePolicy: tap {name!r} gives {getattr(t, 'shape', type(t))}, not a feature map "
                             "[N, C, h, w]")
        if t.shape[0] == n * cams:
            return t
        if t.shape[0] == n and t.shape[-1] % cams == 0:  # the cameras side by side: cut by columns
            c, h, w = t.shape[1], t.shape[2], t.shape[3] // cams
            return t.view(n, c, h, cams, w).permute(0, 3, 1, 2, 4).reshape(n * cams, c, h, w)
        raise ValueError(f"ModulePolicy: tap {name!r} gives {tuple(t.shape)} for {n} frames of {cams} cameras")

    def _merge(self, fm: torch.Tensor) -> torch.Tensor:
        """Inverse of `_per_camera` for the last tap, as the module's own layout (for the gradient pass)."""
        n, cams, c, h, w = fm.shape
        shape = self._last_shape
        if shape[0] == n * cams:
            return fm.reshape(n * cams, c, h, w)
        return fm.permute(0, 2, 3, 1, 4).reshape(n, c, h, cams * w)

    def tapped_pass(self, x: torch.Tensor, grid: tuple[int, int] | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One pass of the module over ``x [N, cams, 3, H, W]``: (the last tap ``[N, cams, C, h, w]``, every tap
        pooled to ``grid`` ``[N·cams, ΣC, h, w]``, or None without a grid)."""
        self._captured = {}
        out = self.module(self.preprocess(x))
        n = x.shape[0]
        taps = [self._per_camera(name, self._captured[name], n) for name in self.tap_names]
        self._last_shape = tuple(self._captured[self.tap_names[-1]].shape)
        fm = taps[-1].view(n, self.cfg.cameras, *taps[-1].shape[1:])
        self._last = _Pass(x, fm, out)
        self._captured = {}
        pooled = torch.cat([F.adaptive_avg_pool2d(t, grid) for t in taps], 1) if grid is not None else None
        return fm, pooled

    def bottleneck(self, fm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(μ, log σ²) of the pass that gave ``fm``; a feature map that takes a gradient reruns the module's layers
        after the last tap on it, so the posterior is a function of it (Grad-CAM)."""
        last = self._last
        if last is None or fm.shape[0] != last.x.shape[0]:
            raise RuntimeError("ModulePolicy.bottleneck reads the feature map of the pass just run")
        out = last.out
        if fm.requires_grad and self.has_posterior:
            self._substitute = self._merge(fm)
            try:
                out = self.module(self.preprocess(last.x))
            finally:
                self._substitute = None
        if self.posterior_of is not None:
            mu, logvar = self.posterior_of(out)
            return mu.reshape(len(fm), -1), logvar.reshape(len(fm), -1)
        mu = fm.mean((-2, -1)).flatten(1)
        return mu, torch.zeros_like(mu)

    def decode(self, z: torch.Tensor, state=None) -> tuple[torch.Tensor, None]:
        """The action of the pass just run ``[N, 1, 2]`` (v m/s, ω rad/s: the config's scales are 1)."""
        if self._last is None:
            raise RuntimeError("ModulePolicy.decode reads the action of the pass just run")
        act = torch.as_tensor(self.action_of(self._last.out)).reshape(-1, 2).float()
        return act.detach()[:, None], None


class _TapEncoder:
    """``model.encoder(x)``: the pass's last feature map, as `VIBPolicy.encoder` gives its own."""

    def __init__(self, policy: ModulePolicy):
        self.policy = policy

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return self.policy.tapped_pass(x)[0]
