"""OOD detection and recognition from the policy's own latent space: KL score, fused Grad-CAM, conformal band, bins."""
