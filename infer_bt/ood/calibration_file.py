"""Reading ``band.json`` for sense before anything uses it: bounded parsing, and every value range-checked.

A calibration that is finite can still be one no calibration produces, and a run on it goes ahead blind: a band
width of 1e300 never fires, a ``top_k`` of 1e9 indexes past the patch grid, a ``file`` of ``/dev/zero`` reads
without end. `read_calibration_file` parses with caps (size, nesting depth, digits of a number, no NaN or Infinity,
not even as ``1e400``), and `check_calibration` checks each section against what `infer-bt calibrate` writes:
bands (`FunctionalBand.from_dict`), bins, the onset and change channels, the smoother, the goal check and every
detector's configuration. Everything it refuses is a ValueError naming the key.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..specfile import finite_number, read_json
from .band import FunctionalBand

MAX_FILE_BYTES = 64_000_000  # the shipped band.json is 0.3 MB
MAX_GRID = 64  # cells of the patch grid on either axis


def read_calibration_file(path: str | Path) -> dict:
    """``band.json`` parsed with bounds (`specfile.read_json`); ValueError (not RecursionError, OverflowError or a
    hang) on anything else. It is not yet checked for sense (`check_calibration`)."""
    cal = read_json(path, MAX_FILE_BYTES)
    if not isinstance(cal, dict):
        raise ValueError("not a calibration (a JSON object is expected)")
    return cal


# --- checks ---------------------------------------------------------------------------------------------------
def _real(d: dict, key: str, where: str, lo: float = -math.inf, hi: float = math.inf, low_open: bool = False) -> None:
    v = d.get(key)
    if not finite_number(v) or not (lo < v if low_open else lo <= v) or not v <= hi:
        interval = f"{'(' if low_open else '['}{lo:g}, {hi:g}]"
        raise ValueError(f"{where}.{key}: {v!r} is not a number in {interval}")


def _whole(d: dict, key: str, where: str, lo: int, hi: int, required: bool = True) -> int | None:
    v = d.get(key)
    if v is None and not required:
        return None
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise ValueError(f"{where}.{key}: {v!r} is not a whole number from {lo} to {hi}")
    return v


def _one_of(d: dict, key: str, where: str, allowed: tuple, default: Any = None) -> None:
    v = d.get(key, default)
    if v not in allowed:
        raise ValueError(f"{where}.{key}: {v!r} is not one of {', '.join(map(str, allowed))}")


def _array(d: dict, key: str, where: str, positive: bool = False, required: bool = True) -> np.ndarray | None:
    v = d.get(key)
    if v is None and not required:
        return None
    try:
        x = np.asarray(v, float)
    except (TypeError, ValueError):
        raise ValueError(f"{where}.{key}: not an array of numbers") from None
    if x.ndim == 0 or x.size == 0 or x.dtype == object or not np.isfinite(x).all() or (positive and not (x > 0).all()):
        raise ValueError(f"{where}.{key}: must be a non-empty array of finite{' positive' if positive else ''} numbers")
    return x


def _file_name(d: dict, key: str, where: str) -> None:
    v = d.get(key)
    if not isinstance(v, str) or not v or "/" in v or "\\" in v or v in (".", "..") or len(v.encode()) > 255:
        raise ValueError(f"{where}.{key}: {v!r} is not the name of a file in the model folder")


def _section(cal: dict, key: str, where: str) -> dict | None:
    v = cal.get(key)
    if v is None:
        return None
    if not isinstance(v, dict):
        raise ValueError(f"{where}{key}: must be a mapping")
    return v


def check_band(d: Any, where: str) -> FunctionalBand:
    """A band entry (`FunctionalBand.from_dict`), its error named by ``where``."""
    try:
        return FunctionalBand.from_dict(d)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: {str(e).removeprefix('band: ')}") from None


def check_detector_config(d: Any, where: str) -> None:
    """A detector's configuration (band.json's ``score``, ``scores.*``, ``detectors.*.detector``)."""
    if not isinstance(d, dict) or not isinstance(d.get("kind"), str):
        raise ValueError(f"{where}: must be a mapping with a kind")
    if "file" in d:
        _file_name(d, "file", where)
    cells = 10_000
    if "grid" in d:
        g = d["grid"]
        if not isinstance(g, list) or len(g) != 2 or not all(isinstance(x, int) and not isinstance(x, bool)
                                                            and 1 <= x <= MAX_GRID for x in g):
            raise ValueError(f"{where}.grid: must be two whole numbers from 1 to {MAX_GRID}")
        cells = 3 * g[0] * g[1]  # three cameras' cells
    _whole(d, "top_k", where, 1, cells, required=False)
    if "shrinkage" in d:
        _real(d, "shrinkage", where, 0.0, 1.0)
    if "bins" in d:
        _one_of(d, "bins", where, ("share", "otsu", "level"))
    if "mean" in d and "precision" in d:  # the Mahalanobis of μ
        mean, precision = _array(d, "mean", where), _array(d, "precision", where)
        assert mean is not None and precision is not None
        if mean.ndim != 1 or precision.shape != (len(mean), len(mean)):
            raise ValueError(f"{where}.precision: must be a square matrix the size of mean ({len(mean)})")
    for key in ("camera_mean", "camera_std"):
        _array(d, key, where, positive=key == "camera_std", required=False)
    prox = d.get("proximity")
    if prox is not None:
        w = f"{where}.proximity"
        if not isinstance(prox, dict):
            raise ValueError(f"{w}: must be a mapping")
        _file_name(prox, "file", w)
        mean, std = _array(prox, "mean", w), _array(prox, "std", w, positive=True)
        assert mean is not None and std is not None
        if mean.shape != std.shape:
            raise ValueError(f"{w}: mean and std must have one shape")
        _real(prox, "offset", w)
        _real(prox, "weight", w, 0.0, 1e9)


def _check_entry(e: dict, where: str) -> None:
    """One detector's entry: its band, bins, onset channel, smoother and change channel."""
    check_band(e.get("band"), f"{where}band")
    bins = _section(e, "bins", where)
    if bins is None:
        raise ValueError(f"{where}bins: missing; recalibrate with `infer-bt calibrate`")
    t = bins.get("thresholds")
    if not isinstance(t, list) or len(t) != 3 or not all(finite_number(x) and x > 0 for x in t):
        raise ValueError(f"{where}bins.thresholds: must be three finite positive numbers")
    _real(bins, "quantile", f"{where}bins", 0.0, 1.0, low_open=True)
    _real(bins, "flat_tol", f"{where}bins", 0.0, 1.0)
    _one_of(bins, "measure", f"{where}bins", ("share", "otsu", "level", "count"), "share")
    onset = _section(e, "onset", where)
    if onset is not None:
        w = f"{where}onset"
        _whole(onset, "history", w, 1, 10_000)
        _real(onset, "floor", w, 0.0, 1e12)
        _one_of(onset, "source", w, ("score", "patch"), "score")
        if onset.get("band") is not None:
            check_band(onset["band"], f"{w}.band")
    smoother = _section(e, "smoother", where)
    if smoother is not None:
        for key in ("q", "r"):
            _real(smoother, key, f"{where}smoother", 0.0, 1e12, low_open=True)
        if smoother.get("p0") is not None:
            _real(smoother, "p0", f"{where}smoother", 0.0, 1e12, low_open=True)
    rise = _section(e, "rise", where)
    if rise is not None:
        _whole(rise, "window", f"{where}rise", 2, 10_000)
        _whole(rise, "base_ticks", f"{where}rise", 1, int(rise["window"]))
        _real(rise, "threshold", f"{where}rise", -1e12, 1e12)
    change = _section(e, "change", where)
    if change is not None:
        w = f"{where}change"
        for key, lo, hi in (("downsample", 1, 16), ("cell", 1, 64), ("shift", 0, 64), ("shift_rows", 0, 64),
                            ("hold", 1, 10_000), ("top_k", 1, 10_000)):
            _whole(change, key, w, lo, hi)
        _real(change, "focal_px", w, 0.0, 1e5)
        if change.get("band") is not None:
            check_band(change["band"], f"{w}.band")


def check_calibration(cal: dict) -> None:
    """Every section of a parsed band.json against what calibration writes; ValueError naming the first bad key."""
    if not isinstance(cal.get("band"), dict) or not isinstance(cal.get("bins"), dict):
        raise ValueError("no 'band' or 'bins' section; recalibrate with `infer-bt calibrate`")
    if cal.get("score") is not None:
        check_detector_config(cal["score"], "score")
    _check_entry(cal, "")
    for name, d in (_section(cal, "scores", "") or {}).items():
        check_detector_config(d, f"scores.{name}")
    for name, alternatives in (_section(cal, "bands", "") or {}).items():
        if not isinstance(alternatives, dict):
            raise ValueError(f"bands.{name}: must be a mapping")
        for kind, band in alternatives.items():
            check_band(band, f"bands.{name}.{kind}")
    for name, e in (_section(cal, "detectors", "") or {}).items():
        if not isinstance(e, dict):
            raise ValueError(f"detectors.{name}: must be a mapping")
        if e.get("detector") is not None:
            check_detector_config(e["detector"], f"detectors.{name}.detector")
        _check_entry(e, f"detectors.{name}.")
    for name, params in (_section(cal, "tree_parameters", "") or {}).items():
        if not isinstance(params, dict):
            raise ValueError(f"tree_parameters.{name}: must be a mapping")
        if "n_consecutive" in params:
            _whole(params, "n_consecutive", f"tree_parameters.{name}", 1, 50)
        if set(params) - {"n_consecutive"}:
            raise ValueError(f"tree_parameters.{name}: only n_consecutive is tuned per detector")
    goal = _section(cal, "goal", "")
    if goal:
        _real(goal, "bound_m", "goal", 0.0, 1000.0)
    for key in ("detector",):
        if key in cal and not isinstance(cal[key], str):
            raise ValueError(f"{key}: must be a detector's name")
    if "tree_parameters_tuned_on" in cal and not isinstance(cal["tree_parameters_tuned_on"], str):
        raise ValueError("tree_parameters_tuned_on: must be a sentence")
