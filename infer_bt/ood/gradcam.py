"""Grad-CAM of the KL on the encoder's last conv layer, fused over the cameras (three, or one).

The three per-camera feature maps are laid side by side into one ``C × h × 3w`` map; α_k is the spatial mean of
∂KL/∂A^k over that whole map, the heatmap is ReLU(Σ_k α_k A^k), bilinearly upsampled to the three-camera image
``H × 3W``. The gradient comes from one ``torch.autograd.grad`` on the feature map kept from the forward pass.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def cam_from(fm: torch.Tensor, grad: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """Heatmap ``[H, cams·W]`` from per-camera activations and their gradients (both ``[cams, C, h, w]``)."""
    alpha = grad.mean(dim=(0, 2, 3))  # the spatial mean over the fused map = over cameras, rows and columns
    per_cam = torch.einsum("c,nchw->nhw", alpha, fm)  # [3, h, w]
    cam = F.relu(per_cam.permute(1, 0, 2).reshape(per_cam.shape[1], -1))  # side by side: [h, 3w]
    return F.interpolate(cam[None, None], size=(image_hw[0], per_cam.shape[0] * image_hw[1]), mode="bilinear", align_corners=False)[0, 0]


def fused_gradcam(kl: torch.Tensor, fm: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """Heatmap ``[H, 3W]`` for a scalar ``kl`` and the feature map ``fm [1, 3, C, h, w]`` it was computed from."""
    (grad,) = torch.autograd.grad(kl, fm)
    with torch.no_grad():
        return cam_from(fm.detach()[0], grad[0], image_hw)
