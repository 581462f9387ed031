"""The on-disk demonstration format (version 1): collected in the simulator or imported from a robot's recordings.

A dataset is a folder::

    DIR/manifest.json          what is in it: format version, split, seeds, styles, config, one entry per episode
    DIR/episodes/ep_000000.npz one file per finished episode (numpy ``savez_compressed``)

Each episode file holds, for T control periods at 10 Hz:

===============  ====================  =================================================
key              shape, dtype          meaning
===============  ====================  =================================================
images           [T, C, H, W, 3] u8    the rig's C cameras (3: left, middle, right; or 1), RGB
executed         [T, 2] f32            the action actually executed (v, ω): expert + DART noise, or as recorded
pose             [T, 3] f32 or f64     (x, y, yaw) before the action, in the odometry frame (f64 from imports)
expert           [T, 2] f32            the clean expert action — the label (optional: simulator only)
s                [T] f32               route progress (m) (optional: simulator only; `Episode.progress`)
lateral          [T] f32               signed offset from the centreline (m, left +) (optional: simulator only)
pedestrian_m     [T] f32               distance to the nearest pedestrian, inf if none (optional: simulator only)
t                [T] f64               each frame's time (s) (optional: imports; collections are 0.1 s apart)
inv_depth        [T, 3, H/8, W/8] f16  mean inverse depth per 8×8 block, ≤ 2 m⁻¹ (optional: collections since 0.6)
goal_images      [G, 3, H, W, 3] u8    goal views on the centreline, every ``goals_every_m`` (optional: ``--goals``)
goal_s           [G] f32               route progress of each goal view (m)
meta             () str                JSON: seed, style, segments, frames
===============  ====================  =================================================

An imported episode (`data.bag_import`, `data.gnm_format`) has no simulator fields: its label is the recorded
action (`Episode.label`) and its route progress is the distance its odometry travelled (`Episode.progress`).

Episodes and the manifest are written atomically (temporary file, then rename) and the manifest is rewritten after
each episode, so an interrupted collection leaves only whole episodes, all listed.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..output_files import write_atomic
from ..specfile import read_json

FORMAT_VERSION = 1
KEYS = ("images", "executed", "pose")
SIM_KEYS = ("expert", "s", "lateral", "pedestrian_m")  # what only a simulator knows: optional
OPTIONAL_KEYS = (*SIM_KEYS, "t", "inv_depth", "goal_images", "goal_s")
# the order keys are stored in (the order of format 1's first writer: its files stay byte-identical)
STORED_ORDER = ("images", "expert", "executed", "pose", "s", "lateral", "pedestrian_m", "t", "inv_depth",
                "goal_images", "goal_s")
PERIOD_S = 0.1  # a collection's control period


@dataclass
class Episode:
    """One episode: images, executed actions and odometry poses, with the simulator's fields when it has them."""

    images: np.ndarray
    executed: np.ndarray
    pose: np.ndarray
    meta: dict
    expert: np.ndarray | None = None
    s: np.ndarray | None = None
    lateral: np.ndarray | None = None
    pedestrian_m: np.ndarray | None = None
    t: np.ndarray | None = None
    inv_depth: np.ndarray | None = None
    goal_images: np.ndarray | None = None
    goal_s: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.executed)

    @property
    def label(self) -> np.ndarray:
        """The action to imitate ``[T, 2]``: the expert's where a simulator gave one, else the executed action."""
        return self.expert if self.expert is not None else self.executed

    def progress(self) -> np.ndarray:
        """Route progress ``[T]`` (m): ``s`` where a simulator gave it, else the distance the odometry travelled."""
        if self.s is not None:
            return self.s
        step = np.hypot(*np.diff(np.asarray(self.pose[:, :2], float), axis=0).T)
        return np.concatenate([[0.0], np.cumsum(step)]).astype(np.float32)

    def times(self) -> np.ndarray:
        """Each frame's time ``[T]`` (s): ``t`` where recorded, else the control period's multiples from 0."""
        return np.asarray(self.t, float) if self.t is not None else np.arange(len(self)) * PERIOD_S


def save_episode(path: Path, ep: Episode) -> str:
    """Write one episode atomically; returns its sha256."""
    import io

    buf = io.BytesIO()
    arrays = {k: getattr(ep, k) for k in STORED_ORDER if getattr(ep, k) is not None}
    np.savez_compressed(buf, **arrays, meta=np.array(json.dumps(ep.meta)))
    data = buf.getvalue()
    write_atomic(path, data)
    return hashlib.sha256(data).hexdigest()


class DatasetError(ValueError):
    """A dataset that cannot be read: a damaged or missing episode file (bad input naming the file, exit 2)."""


def load_episode(path: str | Path) -> Episode:
    """One episode file; `DatasetError` naming it when it is missing, damaged or not an episode."""
    try:
        with np.load(path, allow_pickle=False) as z:
            ep = Episode(**{k: z[k] for k in KEYS}, meta=json.loads(str(z["meta"])),
                         **{k: z[k] for k in OPTIONAL_KEYS if k in z.files})
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
        raise DatasetError(f"{path}: not a readable episode ({type(e).__name__}: {str(e).splitlines()[0][:120]}); "
                           "collect it again (`infer-bt collect` resumes a dataset)") from None
    bad = [k for k in (*SIM_KEYS, "t") if getattr(ep, k) is not None and len(getattr(ep, k)) != len(ep)]
    if ep.images.ndim != 5 or len(ep.images) != len(ep) or len(ep.pose) != len(ep) or bad:
        raise DatasetError(f"{path}: its arrays disagree on the number of frames ({', '.join(bad) or 'images/pose'})")
    return ep


MAX_MANIFEST_BYTES = 256_000_000


def read_manifest(root: str | Path) -> dict:
    """A dataset's manifest, parsed with bounds and its shape checked: ValueError naming the file otherwise (the
    episodes are plain file names inside the dataset folder, each with a frame count)."""
    path = Path(root) / "manifest.json"
    try:
        manifest = read_json(path, MAX_MANIFEST_BYTES)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
    if not isinstance(manifest, dict):
        raise ValueError(f"{path}: not a manifest (a JSON object is expected)")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {manifest.get('format_version')} is not {FORMAT_VERSION}")
    config = manifest.get("config")
    if not isinstance(config, dict) or not isinstance(config.get("rig"), dict):
        raise ValueError(f"{path}: no config with the camera rig (a manifest `infer-bt collect` did not write)")
    episodes = manifest.get("episodes")
    if not isinstance(episodes, list) or not all(
            isinstance(e, dict) and isinstance(e.get("file"), str) and e["file"] and not os.path.isabs(e["file"])
            and ".." not in Path(e["file"]).parts and isinstance(e.get("frames"), int)
            and not isinstance(e["frames"], bool) and e["frames"] >= 0 for e in episodes):
        raise ValueError(f"{path}: episodes must be a list of {{file, frames}}, each file inside the dataset folder")
    return manifest


def write_manifest(root: str | Path, manifest: dict) -> None:
    manifest["counts"] = {
        "episodes": len(manifest["episodes"]),
        "frames": int(sum(e["frames"] for e in manifest["episodes"])),
    }
    write_atomic(Path(root) / "manifest.json", json.dumps(manifest, indent=2))


def manifest_digest(manifest: dict) -> str:
    """A digest of what a dataset holds (episode hashes), for checkpoints to record their data."""
    h = hashlib.sha256()
    for e in manifest["episodes"]:
        h.update(e["sha256"].encode())
    return h.hexdigest()[:16]


def iter_episodes(root: str | Path):
    """Yield every episode listed in the manifest, in order."""
    root = Path(root)
    for e in read_manifest(root)["episodes"]:
        yield load_episode(root / e["file"])
