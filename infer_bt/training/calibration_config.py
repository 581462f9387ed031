"""`CalibrationConfig`: the one source of the calibration settings — the CLI's defaults, `build-default`'s recipe
and band.json's ``calibration`` entry. No torch here, so the CLI reads its defaults without loading a model."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass
class CalibrationConfig:
    """How a model is calibrated.

    Attributes:
        detector: the folder's default detector (``auto``: proximity when there is a proximity net, else patch).
        detectors: which detectors to fit (None: every one the model supports; the default is always fitted).
        alpha: the band's significance level; T: the window length in ticks (the band's time axis).
        onset_alpha: the onset channel's level (0: no onset channel); onset_history: ticks its level is the median
            of; onset_source: ``score`` (the detector's own) or ``patch`` (the proximity detector's appearance part).
        change_alpha: the change channel's level (`ood.change`: what the previous frame cannot explain; 0: none);
            change_hold: ticks it stays OOD once its score passed the bound (at least the missions'
            ``n_consecutive``, or a one-tick appearance is never confirmed).
        debounce: the band and the onset channel are fitted for a detector that waits for this many consecutive
            ticks outside a bound (run missions with ``detection.n_consecutive`` at least this; 1 is the paper's
            band, where every tick outside is an alarm).
        held_out: the fraction of episodes kept out of fitting, for the reported false-alarm rates.
        seed: fixes the fit / held-out split, the bands' C_μ / C_w split and the patch channels.
        heatmap_every: every n-th fit frame's heatmap fits the bins.
        patch_top_k, patch_dims: the patch score's top-k mean, and how many tapped channels its Gaussians keep
            (None: all).
        vib_kl_sides: 2 (default) fits the paper's KL a two-sided band (the KL falls for a black frame); 1 the
            paper's upper band. vib_kl_smoothing: the ratio q/r of a Kalman smoother on the KL (None: none).
            vib_kl_bins: ``share`` or ``otsu`` (the authors' Otsu-binarised Grad-CAM). vib_kl_per_camera: score the
            largest standardised deviation of a camera's KL (needs a ``per_camera`` bottleneck).
    """

    detector: str = "auto"
    detectors: tuple[str, ...] | None = None
    alpha: float = 0.05
    T: int = 100
    onset_alpha: float = 0.02
    onset_history: int = 10
    onset_source: str = "score"
    change_alpha: float = 0.02
    change_hold: int = 10
    debounce: int = 3
    held_out: float = 0.3
    seed: int = 0
    heatmap_every: int = 3
    patch_top_k: int = 5
    patch_dims: int | None = None
    vib_kl_sides: int = 2
    vib_kl_smoothing: float | None = None
    vib_kl_bins: str = "share"
    vib_kl_per_camera: bool = False

    def __post_init__(self) -> None:
        if self.onset_source not in ("score", "patch"):
            raise ValueError("CalibrationConfig.onset_source must be score or patch")
        if not 0 <= self.change_alpha < 1:
            raise ValueError("CalibrationConfig.change_alpha must be in [0, 1)")
        if self.change_hold < 1:
            raise ValueError("CalibrationConfig.change_hold must be at least 1")
        if self.vib_kl_sides not in (1, 2):
            raise ValueError("CalibrationConfig.vib_kl_sides must be 1 or 2")
        if self.vib_kl_bins not in ("share", "otsu"):
            raise ValueError("CalibrationConfig.vib_kl_bins must be share or otsu")
        if self.detectors is not None:  # the names are checked against the registered kinds by `calibrate`
            self.detectors = tuple(self.detectors)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["detectors"] = list(self.detectors) if self.detectors is not None else None
        return d

    @staticmethod
    def from_dict(d: dict) -> "CalibrationConfig":
        """From a recipe or band.json entry (``score`` is the older name of ``detector``)."""
        d = dict(d)
        if "score" in d:
            d.setdefault("detector", d.pop("score"))
        known = {f.name for f in fields(CalibrationConfig)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"CalibrationConfig: unknown settings {sorted(unknown)}")
        return CalibrationConfig(**d)
