"""Model folders: where an OOD-aware policy named in a mission lives, and its calibrated band, read without torch.

A name is a shipped model (``default``, in package data) or a folder holding ``policy.pt`` and ``band.json``
(``infer-bt train`` / ``calibrate``). Reading only ``band.json`` lets `infer-bt validate` check a mission's detection
fields against the calibration in well under a second.
"""

from __future__ import annotations

import json
from pathlib import Path

from .band import FunctionalBand

ASSETS = Path(__file__).resolve().parent.parent / "assets"
REQUIRED = ("policy.pt", "band.json")


def policy_folder(name_or_dir: str | Path) -> Path:
    """The folder of a shipped model (by name) or the given folder."""
    shipped = ASSETS / str(name_or_dir)
    return shipped if shipped.is_dir() else Path(name_or_dir)


def missing_files(folder: Path) -> list[str]:
    """What a model folder lacks of ``policy.pt`` and ``band.json`` (empty when it is complete)."""
    return [f for f in REQUIRED if not (folder / f).is_file()]


def calibrated_band(folder: Path) -> FunctionalBand:
    """The band the policy in ``folder`` was calibrated with (its ``band.json``)."""
    return FunctionalBand.from_dict(json.loads((folder / "band.json").read_text())["band"])
