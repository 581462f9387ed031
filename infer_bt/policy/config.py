"""Model configuration, stored inside every checkpoint."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

from ..sim.render import CameraRig


@dataclass
class PolicyConfig:
    """A VIB policy: shared per-camera CNN → bottleneck q(z|o) = N(μ, diag σ²) → (GRU) → MLP → (v, ω).

    Attributes:
        arch: ``dec`` (temporal: a GRU over the latents, state reset explicitly), ``inet`` (single frame) or ``gnm``
            (image-goal-conditioned, `policy.gnm`: each camera's view stacked with the goal's, a context of past
            latents, and a temporal-distance head beside the action).
        image: (height, width) of each camera image.
        cameras: how many cameras the rig has, side by side: 3 (left, middle, right) or 1 (the paper's authors'
            robot). The encoder is shared by the cameras either way; the heatmap's bins are the thirds of the
            cameras' columns.
        channels: conv channels; the last conv layer is the Grad-CAM target. With three stride-2 convs a 64×48
            image gives a 6×8 map: 8 columns per camera, so the three heatmap bins mean something.
        latent: K, the bottleneck size.
        bottleneck: ``fused`` (one head over all three cameras' features) or ``per_camera`` (a shared head per camera,
            K/3 latents each, concatenated) — the latter keeps a side camera's content in its own latents.
        beta: weight of KL[q(z|o) ‖ N(0, I)] in the loss.
        hidden: GRU / MLP width.
        seq_len: training sequence length for ``dec`` (truncated back-propagation through time).
        v_scale, omega_scale: action normalisation (the platform's limits).
        camera_height_m, fov_deg: the camera rig the training data was rendered with (taken from the dataset's
            manifest at training time), so evaluations render what the model was trained to see.
        depth_weight: weight of an auxiliary loss in training — a 1×1 conv on the last feature map predicts each
            cell's mean inverse depth (the simulator's ``inv_depth`` label). 0: no such head. It is never used at
            inference; it makes the encoder's features say how near things are, which the action alone does not
            need (a pedestrian 1 m beside the robot looks like a tree trunk 2 m away) and the patch score does.
        context: ``gnm``: past frames' latents the action head reads beside the current one.
        goal_horizon_m: ``gnm``: goals are sampled up to this far ahead in training; the distance head's output is
            in units of it (1 = this far or more: also what a goal from another route is labelled).
        goal_negatives: ``gnm``: share of training windows whose goal comes from another route (distance 1, no
            action loss), so a goal the robot cannot reach reads far.
        distance_weight: ``gnm``: weight of the distance head's squared error in the loss.
        goals_every_m: ``gnm``: spacing of the goal chain it is trained and deployed with (the collection's).
        advance_m: ``gnm``: the chain moves to the next goal when the distance head puts the current one this near.
    """

    arch: Literal["dec", "inet", "gnm"] = "dec"
    image: tuple[int, int] = (CameraRig.height, CameraRig.width)
    cameras: int = CameraRig.cameras
    channels: tuple[int, ...] = (16, 32, 32)
    latent: int = 64
    bottleneck: Literal["fused", "per_camera"] = "fused"
    beta: float = 1e-4
    hidden: int = 128
    seq_len: int = 16
    v_scale: float = 1.0
    omega_scale: float = 1.5
    logvar_min: float = -10.0
    logvar_max: float = 4.0
    camera_height_m: float = CameraRig.height_m
    fov_deg: float = CameraRig.fov_deg
    depth_weight: float = 0.0
    context: int = 3
    goal_horizon_m: float = 6.0
    goal_negatives: float = 0.25
    distance_weight: float = 1.0
    goals_every_m: float = 2.0
    advance_m: float = 1.0

    @property
    def goal_conditioned(self) -> bool:
        return self.arch == "gnm"

    def rig(self):
        return CameraRig(width=self.image[1], height=self.image[0], height_m=self.camera_height_m, fov_deg=self.fov_deg,
                         cameras=self.cameras)

    def take_rig(self, rig: dict) -> None:
        """Set the camera fields from a dataset manifest's rig (the model is for the cameras its data came from)."""
        self.image = (rig["height"], rig["width"])
        self.camera_height_m, self.fov_deg = rig["height_m"], rig["fov_deg"]
        self.cameras = int(rig.get("cameras", 3))

    def to_dict(self) -> dict:
        """The config as checkpoints store it (``cameras`` only when it is not 3, as for `CameraRig.to_dict`)."""
        d = asdict(self)
        if self.cameras == 3:
            del d["cameras"]
        return d

    @staticmethod
    def from_dict(d: dict) -> "PolicyConfig":
        d = dict(d)
        d["image"] = tuple(d["image"])
        d["channels"] = tuple(d["channels"])
        return PolicyConfig(**d)


@dataclass
class TrainConfig:
    """How to train (kept separate from what the model is)."""

    epochs: int = 8
    batch: int = 32  # sequences (dec) or frames / seq_len (inet keeps the same frames per step)
    lr: float = 1e-3
    weight_decay: float = 1e-5
    val_fraction: float = 0.1
    threads: int = 2
    max_minutes: float | None = None


@dataclass
class ConfigFile:
    model: PolicyConfig = field(default_factory=PolicyConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    @staticmethod
    def load(path: str | Path | None) -> "ConfigFile":
        """``model:`` and ``train:`` sections of a YAML file; missing keys keep their defaults."""
        from ..specfile import SpecError, read_yaml

        if path is None:
            return ConfigFile()
        data, lines = read_yaml(path)  # the core schema, bounded, every error at its line
        if not isinstance(data, dict):
            raise SpecError(path, 1, None, "a config file is a mapping with model: and train: sections")
        unknown = set(data) - {"model", "train"}
        if unknown:
            key = sorted(map(str, unknown))[0]
            raise SpecError(path, lines.get((key,)), key, "unknown section (expected model, train)")
        for section in ("model", "train"):
            if not isinstance(data.get(section) or {}, dict):
                raise SpecError(path, lines.get((section,)), section, "must be a mapping of settings")
        base = PolicyConfig().to_dict()
        base.update(data.get("model") or {})
        try:
            return ConfigFile(PolicyConfig.from_dict(base), TrainConfig(**(data.get("train") or {})))
        except (TypeError, ValueError) as e:
            raise SpecError(path, None, None, f"{type(e).__name__}: {e}") from None
