"""`BaselineConfig`: the one config dataclass of the paper's external baselines (its Table I), stored in every
baseline checkpoint so a checkpoint rebuilds its own net."""

from __future__ import annotations

from dataclasses import asdict, dataclass

# what `infer-bt train-baseline` trains, each net once: ``vae`` serves the detectors vae_r and vae_kl
NETS = ("flow", "rnd", "ae", "vae")
NET_OF = {"flow": "flow", "rnd": "rnd", "ae": "ae", "vae_r": "vae", "vae_kl": "vae"}


@dataclass
class BaselineConfig:
    """One external baseline's net. Every baseline reads the three camera images, each average-pooled by
    ``downsample`` (48 × 64 → 24 × 32 by default), and never the policy's features.

    Attributes:
        net: ``flow`` (density of a PCA embedding), ``rnd`` (random network distillation on images + action),
            ``ae`` (convolutional autoencoder) or ``vae`` (its variational twin, for vae_r and vae_kl).
        image: the camera image the policy sees (H, W).
        downsample: average-pooling factor before the net.
        channels: the conv blocks (stride 2 each) of the autoencoders' encoder and of the RND nets.
        latent: the autoencoders' code size per camera.
        beta: the VAE's KL weight (1: the standard ELBO).
        flow_pool: the flow's embedding pools each camera by this factor more (24 × 32 → 12 × 16) before the PCA.
        flow_dims: PCA components the flow models (whitened).
        flow_transforms, flow_hidden: the masked autoregressive flow's depth and hidden widths (zuko's MAF).
        rnd_channels, rnd_hidden, rnd_out: the RND nets' conv blocks (down to 3 × 4: a small flat layer keeps the
            two nets under a megabyte), hidden width and output size.
    """

    net: str
    image: tuple[int, int] = (48, 64)
    downsample: int = 2
    channels: tuple[int, ...] = (16, 32)
    latent: int = 32
    beta: float = 1.0
    flow_pool: int = 2
    flow_dims: int = 32
    flow_transforms: int = 3
    flow_hidden: tuple[int, ...] = (128, 128)
    rnd_channels: tuple[int, ...] = (16, 32, 32)
    rnd_hidden: int = 64
    rnd_out: int = 64

    def __post_init__(self) -> None:
        if self.net not in NETS:
            raise ValueError(f"BaselineConfig.net must be one of {', '.join(NETS)}, not {self.net!r}")
        h, w = self.input_hw
        n = {"ae": 2 ** len(self.channels), "vae": 2 ** len(self.channels), "rnd": 2 ** len(self.rnd_channels),
             "flow": self.flow_pool}[self.net]
        if h % n or w % n:
            raise ValueError(f"BaselineConfig: the {self.net} net needs the pooled image ({h} x {w}) to divide by {n}")

    @property
    def input_hw(self) -> tuple[int, int]:
        return self.image[0] // self.downsample, self.image[1] // self.downsample

    def grid(self, blocks: tuple[int, ...]) -> tuple[int, int]:
        """The map after ``blocks`` stride-2 blocks over the pooled image."""
        n = 2 ** len(blocks)
        return self.input_hw[0] // n, self.input_hw[1] // n

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @staticmethod
    def from_dict(d: dict) -> "BaselineConfig":
        return BaselineConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
