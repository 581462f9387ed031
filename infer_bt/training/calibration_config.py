"""`CalibrationConfig`: the one source of the calibration settings — the CLI's defaults, `build-default`'s recipe
and band.json's ``calibration`` entry. No torch here, so the CLI reads its defaults without loading a model."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any


def _setting(default: Any, help: str, **meta: Any) -> Any:
    """A field the command line takes (``infer-bt calibrate``): its default, help text and range, declared once.

    ``ge`` / ``le``: the range (checked here for every caller); ``choices``: the allowed words; ``option``: the
    flags (default ``--field-name``); ``none_as``: the command-line value that means None."""
    return field(default=default, metadata={"help": help, **meta})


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

    detector: str = _setting("auto", "the folder's default detector (`infer-bt detectors` lists the kinds): every "
                             "kind is fitted and can drive a run (run --detector); auto: proximity when proximity.pt "
                             "is there, else patch", option=("--detector", "--score"))
    detectors: tuple[str, ...] | None = None
    alpha: float = _setting(0.05, "significance level", ge=0.001, le=0.5)
    T: int = _setting(100, "T: calibration window length in steps", ge=5, option=("--chunk",))
    onset_alpha: float = _setting(0.02, "significance level of the onset channel (the score over the median of its "
                                  "last --onset-history ticks; catches sudden onsets under the band); the detector's "
                                  "nominal false-alarm rate is at most alpha + this; 0: off", ge=0.0, le=0.5)
    onset_history: int = _setting(10, "ticks the onset channel's recent level is the median of", ge=1)
    onset_source: str = _setting("score", "what the onset ratio is taken of: score (the detector's own) or patch (its "
                                 "appearance part, for the proximity detector)", choices=("score", "patch"))
    change_alpha: float = _setting(0.02, "significance level of the change channel (what the previous frame, shifted "
                                   "by the robot's motion, cannot explain: something that appeared within a tick); "
                                   "0: off", ge=0.0, le=0.5)
    change_hold: int = _setting(10, "ticks the change channel stays OOD after its score passed the bound (at least "
                                "the missions' detection.n_consecutive)", ge=1)
    debounce: int = _setting(3, "fit the bands for a detector that waits for this many consecutive ticks outside a "
                             "bound (run missions with detection.n_consecutive at least this; the shipped trees wait "
                             "3); 1: every tick outside is an alarm (the paper's band)", ge=1, le=50)
    held_out: float = 0.3
    seed: int = _setting(0, "fixes the C_mu / C_w and held-out splits (and the patch channels)", ge=0, le=2**32 - 1)
    heatmap_every: int = 3
    patch_top_k: int = 5
    patch_dims: int | None = _setting(None, "feature channels the patch score's per-cell Gaussians keep, drawn at "
                                      "random with --seed (PaDiM's reduction: fewer is faster; 40 of the default "
                                      "encoder's 80 lost close-pedestrian detections); 0: all (shipped)", ge=0,
                                      none_as=0)
    vib_kl_sides: int = _setting(2, "2: a two-sided band for the paper's KL (it falls for a black frame); 1: the "
                                 "paper's upper band", ge=1, le=2)
    vib_kl_smoothing: float | None = _setting(None, "a Kalman smoother on the paper's KL, as the ratio of its process "
                                              "to measurement variance (smaller: smoother); 0: none", ge=0.0,
                                              none_as=0.0)
    vib_kl_bins: str = _setting("share", "the paper's KL heatmap bins: share (each bin's share of the Grad-CAM mass) or "
                                "otsu (Otsu-binarised Grad-CAM, as the authors' code)", choices=("share", "otsu"))
    vib_kl_per_camera: bool = False

    def __post_init__(self) -> None:
        for f in fields(self):
            m = f.metadata
            v = getattr(self, f.name)
            if not m or v is None:
                continue
            if "choices" in m and v not in m["choices"]:
                raise ValueError(f"CalibrationConfig.{f.name} must be {' or '.join(m['choices'])}, not {v!r}")
            if ("ge" in m and v < m["ge"]) or ("le" in m and v > m["le"]):
                raise ValueError(f"CalibrationConfig.{f.name}: {v!r} is outside {m.get('ge', '')}..{m.get('le', '')}")
        if self.detectors is not None:  # the names are checked against the registered kinds by `calibrate`
            self.detectors = tuple(self.detectors)

    @classmethod
    def options(cls) -> list:
        """The settings the command line takes, each with its default, help, range and flags (field metadata)."""
        return [f for f in fields(cls) if f.metadata]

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
