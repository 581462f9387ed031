"""The missions and trees shipped with the package, found by name from any directory.

They live at the top of the repository (``missions/``, ``trees/``) and install as the resource packages
``infer_bt.missions`` and ``infer_bt.trees``. A name resolves to a file there; a path given by the user always wins
(`resolve`).
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

TREE_SUFFIXES = (".yaml", ".yml", ".xml")
MISSION_SUFFIXES = (".yaml", ".yml")
SCENARIO_PREFIX = "nf"  # scenario missions (one failure type each, the paper's protocol): nf1_…, nf2_…


def folder(package: str) -> Path:
    """The folder a resource package (``infer_bt.trees``, ``infer_bt.missions``) is installed in."""
    return Path(str(importlib.resources.files(package)))


def _files(package: str, suffixes: tuple[str, ...]) -> dict[str, Path]:
    return {f.stem: f for f in sorted(folder(package).iterdir()) if f.suffix in suffixes and f.is_file()}


def trees() -> dict[str, Path]:
    """Built-in trees by name (``infer``, ``infer_blind``, ``il_only``)."""
    return _files("infer_bt.trees", TREE_SUFFIXES)


def missions() -> dict[str, Path]:
    """Built-in missions by name (``campus_300m`` and the scenario missions)."""
    return _files("infer_bt.missions", MISSION_SUFFIXES)


def scenario_missions() -> list[Path]:
    """The built-in scenario missions (``nf*``), the default of ``infer-bt eval``."""
    return [p for n, p in missions().items() if n.startswith(SCENARIO_PREFIX)]


def resolve(name_or_path: str | Path, kind: str, suffixes: tuple[str, ...]) -> Path | None:
    """A user's path if it names a file or has a file suffix; else the built-in ``kind`` ('tree' or 'mission') of
    that name; None when there is neither."""
    p = Path(name_or_path)
    if p.suffix in suffixes or os.path.lexists(p) or len(p.parts) > 1:  # lexists: False for a name too long to exist
        return p
    table = trees() if kind == "tree" else missions()
    return table.get(str(name_or_path))
