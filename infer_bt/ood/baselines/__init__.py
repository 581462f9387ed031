"""The paper's external OOD baselines (flow, RND, autoencoder, VAE by reconstruction, VAE by KL) as detectors."""

from .config import NET_OF, NETS, BaselineConfig  # noqa: F401
from .detectors import (  # noqa: F401  (registers the kinds)
    BASELINES,
    AEDetector,
    BaselineDetector,
    FlowDetector,
    RNDDetector,
    VAEKLDetector,
    VAEReconstructionDetector,
    load_baselines,
)
