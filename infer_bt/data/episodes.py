"""The on-disk demonstration format (version 1).

A dataset is a folder::

    DIR/manifest.json          what is in it: format version, split, seeds, styles, config, one entry per episode
    DIR/episodes/ep_000000.npz one file per finished episode (numpy ``savez_compressed``)

Each episode file holds, for T control periods at 10 Hz:

===============  ====================  =================================================
key              shape, dtype          meaning
===============  ====================  =================================================
images           [T, 3, H, W, 3] u8    left, middle, right camera, RGB
expert           [T, 2] f32            the clean expert action (v, ω) — the label
executed         [T, 2] f32            the action actually executed (expert + DART noise)
pose             [T, 3] f32            (x, y, yaw) before the action
s                [T] f32               route progress (m)
lateral          [T] f32               signed offset from the centreline (m, left +)
pedestrian_m     [T] f32               distance to the nearest pedestrian (inf if none)
inv_depth        [T, 3, H/8, W/8] f16  mean inverse depth per 8×8 block, ≤ 2 m⁻¹ (optional: collections since 0.6)
goal_images      [G, 3, H, W, 3] u8    goal views on the centreline, every ``goals_every_m`` (optional: ``--goals``)
goal_s           [G] f32               route progress of each goal view (m)
meta             () str                JSON: seed, style, segments, frames
===============  ====================  =================================================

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
KEYS = ("images", "expert", "executed", "pose", "s", "lateral", "pedestrian_m")
OPTIONAL_KEYS = ("inv_depth", "goal_images", "goal_s")


@dataclass
class Episode:
    images: np.ndarray
    expert: np.ndarray
    executed: np.ndarray
    pose: np.ndarray
    s: np.ndarray
    lateral: np.ndarray
    pedestrian_m: np.ndarray
    meta: dict
    inv_depth: np.ndarray | None = None
    goal_images: np.ndarray | None = None
    goal_s: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.expert)


def save_episode(path: Path, ep: Episode) -> str:
    """Write one episode atomically; returns its sha256."""
    import io

    buf = io.BytesIO()
    extra = {k: getattr(ep, k) for k in OPTIONAL_KEYS if getattr(ep, k) is not None}
    np.savez_compressed(buf, **{k: getattr(ep, k) for k in KEYS}, **extra, meta=np.array(json.dumps(ep.meta)))
    data = buf.getvalue()
    write_atomic(path, data)
    return hashlib.sha256(data).hexdigest()


class DatasetError(ValueError):
    """A dataset that cannot be read: a damaged or missing episode file (bad input naming the file, exit 2)."""


def load_episode(path: str | Path) -> Episode:
    """One episode file; `DatasetError` naming it when it is missing, damaged or not an episode."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return Episode(**{k: z[k] for k in KEYS}, meta=json.loads(str(z["meta"])),
                           **{k: z[k] for k in OPTIONAL_KEYS if k in z.files})
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
        raise DatasetError(f"{path}: not a readable episode ({type(e).__name__}: {str(e).splitlines()[0][:120]}); "
                           "collect it again (`infer-bt collect` resumes a dataset)") from None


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
