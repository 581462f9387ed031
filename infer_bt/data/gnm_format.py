"""The GNM / ViNT dataset layout, both ways: what the visualnav-transformer training code reads and writes.

A dataset is a folder of trajectories, one sub-folder each::

    DIR/<trajectory>/0.jpg, 1.jpg, …     one camera's frames, in order
    DIR/<trajectory>/traj_data.pkl       {"position": [T, 2] float64, "yaw": [T] float64} (odometry, metres and rad)

Import gives one episode per trajectory: the frames (one camera, resized to the rig only when their size differs),
the poses in float64 as written, each frame's time at ``hz``, and actions from the odometry
(`bag_import.odometry_actions`); the last frame has no next pose, so its action is a stop (0, 0), stated in the
episode's meta. Export writes each episode's poses back bit for bit and its frames as JPEG: a folder imported and
exported again differs from the original only in the JPEG encoding. The pickles are read with an unpickler that
admits numpy arrays and plain containers only (a pickle from elsewhere can run code otherwise).
"""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path
from typing import Callable

import numpy as np

from ..output_files import write_atomic
from ..sim.render import CameraRig
from .bag_import import odometry_actions
from .episodes import FORMAT_VERSION, Episode, iter_episodes, read_manifest, save_episode, write_manifest

TRAJ_FILE = "traj_data.pkl"
JPEG_QUALITY = 95
MAX_PICKLE_BYTES = 64_000_000
_ALLOWED = {
    ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"), ("builtins", "float"), ("builtins", "list"), ("builtins", "dict"),
}


class _ArraysOnly(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"{module}.{name} is not an array (only numpy arrays and lists are read)")


def read_traj_data(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``traj_data.pkl`` → (position ``[T, 2]`` float64, yaw ``[T]`` float64); ValueError naming the file."""
    try:
        data = path.read_bytes()
        if len(data) > MAX_PICKLE_BYTES:
            raise ValueError(f"larger than {MAX_PICKLE_BYTES // 1_000_000} MB")
        d = _ArraysOnly(io.BytesIO(data)).load()
        position = np.asarray(d["position"], np.float64)
        yaw = np.asarray(d["yaw"], np.float64).reshape(-1)
    except (OSError, pickle.UnpicklingError, EOFError, KeyError, TypeError, ValueError, IndexError) as e:
        raise ValueError(f"{path}: not a GNM trajectory file ({type(e).__name__}: {e})") from None
    if position.ndim != 2 or position.shape[1] < 2 or len(position) != len(yaw):
        raise ValueError(f"{path}: position must be [T, 2] and yaw [T] (got {position.shape} and {yaw.shape})")
    if not (np.isfinite(position).all() and np.isfinite(yaw).all()):
        raise ValueError(f"{path}: position and yaw must be finite")
    return position[:, :2], yaw


def trajectories(root: Path) -> list[Path]:
    """The trajectory folders of a GNM dataset (those holding a ``traj_data.pkl``), in name order."""
    if not root.is_dir():
        raise ValueError(f"{root}: not a folder of GNM trajectories")
    found = sorted((p.parent for p in root.glob(f"*/{TRAJ_FILE}")), key=lambda p: p.name)
    if not found:
        raise ValueError(f"{root}: no trajectory folders (each holds {TRAJ_FILE} and 0.jpg, 1.jpg, …)")
    return found


def _frames(folder: Path, n: int) -> list[Path]:
    frames = []
    for i in range(n):
        p = next((folder / f"{i}{ext}" for ext in (".jpg", ".jpeg", ".png") if (folder / f"{i}{ext}").is_file()), None)
        if p is None:
            raise ValueError(f"{folder}: frame {i} of {n} is missing ({i}.jpg)")
        frames.append(p)
    return frames


def import_gnm(root: str | Path, out: str | Path, rig: CameraRig, hz: float = 10.0, split: str = "train",
               on_progress: Callable[[int, int], None] | None = None) -> dict:
    """Import the GNM dataset ``root`` into the episode folder ``out`` (resumed when interrupted); returns the
    manifest. The rig must have one camera."""
    import cv2

    root, out = Path(root), Path(out)
    if rig.cameras != 1:
        raise ValueError("a GNM dataset has one camera: import it into a one-camera rig (--cameras 1)")
    trajs = trajectories(root)
    config = {"rig": rig.to_dict(), "source": {"gnm": root.name, "hz": hz}}
    if (out / "manifest.json").exists():
        manifest = read_manifest(out)
        if manifest["config"] != config or manifest.get("split") != split:
            raise ValueError(f"{out} holds a different dataset; choose another --out")
    else:
        manifest = {"format_version": FORMAT_VERSION, "seed": None, "split": split, "style": None, "config": config,
                    "episodes": []}
    done = {e["index"] for e in manifest["episodes"]}
    for i, folder in enumerate(trajs):
        if on_progress:
            on_progress(i, len(trajs))
        if i in done:
            continue
        position, yaw = read_traj_data(folder / TRAJ_FILE)
        images = []
        for p in _frames(folder, len(yaw)):
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"{p}: not a readable image")
            if bgr.shape[:2] != (rig.height, rig.width):
                bgr = cv2.resize(bgr, (rig.width, rig.height), interpolation=cv2.INTER_AREA)
            images.append(bgr[None, ..., ::-1])
        pose = np.column_stack([position, yaw])
        times = np.arange(len(yaw)) / hz
        executed = np.zeros((len(yaw), 2), np.float32)
        if len(yaw) > 1:
            executed[:-1] = odometry_actions(pose, times)
        ep = Episode(images=np.stack(images).astype(np.uint8), executed=executed, pose=pose, t=times,
                     meta={"source": "gnm", "name": folder.name, "frames": len(yaw), "last_action": "stop"})
        name = f"episodes/ep_{i:06d}.npz"
        manifest["episodes"].append({"index": i, "file": name, "frames": len(ep), "sha256": save_episode(out / name, ep),
                                     "name": folder.name})
        manifest["episodes"].sort(key=lambda e: e["index"])
        write_manifest(out, manifest)
    write_manifest(out, manifest)
    return manifest


def export_gnm(data: str | Path, out: str | Path, camera: int | None = None,
               on_progress: Callable[[int, int], None] | None = None) -> int:
    """Write the episodes of ``data`` as a GNM dataset under ``out`` (created); ``camera`` picks which camera's
    frames (None: the only one, or the middle of three). Returns the number of trajectories written."""
    import cv2

    data, out = Path(data), Path(out)
    manifest = read_manifest(data)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out}: exists and is not empty; choose another folder")
    n = len(manifest["episodes"])
    for k, (entry, ep) in enumerate(zip(manifest["episodes"], iter_episodes(data))):
        if on_progress:
            on_progress(k, n)
        cams = ep.images.shape[1]
        cam = (cams // 2) if camera is None else camera
        if not 0 <= cam < cams:
            raise ValueError(f"--camera: {cam} is not one of the episodes' {cams} cameras")
        name = _safe(entry.get("name") or ep.meta.get("name") or f"{data.name}_{entry.get('index', k)}")
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        for i, img in enumerate(ep.images[:, cam, ..., :3]):
            ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                raise ValueError(f"{folder / f'{i}.jpg'}: cannot encode")
            write_atomic(folder / f"{i}.jpg", buf.tobytes())
        pose = np.asarray(ep.pose, np.float64)
        traj = {"position": np.ascontiguousarray(pose[:, :2]), "yaw": np.ascontiguousarray(pose[:, 2])}
        write_atomic(folder / TRAJ_FILE, pickle.dumps(traj))
    return n


def _safe(name: str) -> str:
    """A trajectory name as a folder name (what GNM's own processing scripts keep: letters, digits, ``_-.``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".") or "trajectory"
