"""Model folders: where an OOD-aware policy named in a mission lives, and its calibrated band, read without torch.

A name is a shipped model (``default``, in package data) or a folder holding ``policy.pt`` and ``band.json``
(``infer-bt train`` / ``calibrate``). Reading only ``band.json`` lets `infer-bt validate` check a mission's detection
fields against the calibration in well under a second.
"""

from __future__ import annotations

import os
import stat
import zipfile
from pathlib import Path

from ..specfile import stat_or_none
from .calibration_file import check_calibration, read_calibration_file

ASSETS = Path(__file__).resolve().parent.parent / "assets"
REQUIRED = ("policy.pt", "band.json")


def policy_folder(name_or_dir: str | Path) -> Path:
    """The folder of a shipped model (by name) or the given folder."""
    shipped = ASSETS / str(name_or_dir)
    return shipped if os.path.isdir(shipped) else Path(name_or_dir)  # os.path: False for a name too long


def is_goal_conditioned(name_or_dir: str | Path) -> bool:
    """Whether a model folder holds a goal-conditioned policy (its band.json has the goal check); False for a folder
    that cannot be read (the checks that need it report that)."""
    try:
        return bool(read_calibration_file(policy_folder(name_or_dir) / "band.json").get("goal"))
    except (OSError, ValueError):
        return False


def missing_files(folder: Path) -> list[str]:
    """What a model folder lacks of ``policy.pt`` and ``band.json`` (empty when it is complete)."""
    return [f for f in REQUIRED if not os.path.isfile(folder / f)]


class ModelFolderError(ValueError):
    """A model folder that cannot be used: a file missing, damaged, or a calibration that is not finite."""


def read_calibration(folder: Path) -> dict:
    """``band.json`` parsed with bounds and checked for sense (`calibration_file`): every band finite, able to fire
    and what calibration produces; every count and size in range."""
    path = folder / "band.json"
    try:
        cal = read_calibration_file(path)
        check_calibration(cal)
    except ValueError as e:
        raise ModelFolderError(f"{path}: {e}; recalibrate with `infer-bt calibrate`") from None
    return cal


def canonical_name(kind: str, known=()) -> str:
    """A detector kind's name for any of its names (older band.json files call the paper's KL ``kl``). A name in
    ``known`` (a band.json's own) is taken as it is; any other is looked up among the registered kinds' aliases
    (`detectors.canonical`, which loads the detectors and torch: so only names a band.json does not hold do)."""
    if kind in known:
        return kind
    from .detectors import canonical

    return canonical(kind)


def default_name(cal: dict) -> str:
    """The name of a band.json's default detector (``detector``, a kind's own name as calibrate writes it; older
    files name the default only by its score's kind)."""
    return cal.get("detector") or canonical_name((cal.get("score") or {}).get("kind", "vib_kl"))


def calibrated_names(cal: dict) -> list[str]:
    """Every detector a band.json can drive a run with: its default, then the other complete entries."""
    return [default_name(cal), *(n for n in cal.get("detectors", {}) if n != default_name(cal))]


# A calibrated detector's name with one of these suffixes runs it with the folder's change channel attached, or with
# its own removed: the comparison with and without the channel, for every detector (the channel reads the images,
# not the score, so one fitted channel serves any detector).
CHANGE_VARIANTS = {"+change": True, "-change": False}


def split_variant(name: str) -> tuple[str, bool | None]:
    """(the calibrated detector, True: with the folder's change channel / False: without one / None: as calibrated)."""
    for suffix, on in CHANGE_VARIANTS.items():
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], on
    return name, None


def detector_names(cal: dict) -> list[str]:
    """Every name a run may give: the calibrated detectors, and each with ``+change`` / ``-change`` where the folder
    has a change channel to attach."""
    names = calibrated_names(cal)
    variants = [n + s for n in names for s in CHANGE_VARIANTS] if cal.get("change") else []
    return [*names, *variants]


def chosen_detector(cal: dict, *names: str | None) -> str:
    """The detector a run uses, by its kind's own name (with its change variant, `split_variant`): the first of
    ``names`` given (an option, then a mission's field), else the folder's default. The one place a detector name is
    resolved."""
    name = next((n for n in names if n), None)
    if not name:
        return default_name(cal)
    base, on = split_variant(name)
    suffix = "" if on is None else "+change" if on else "-change"
    return canonical_name(base, calibrated_names(cal)) + suffix


def detector_entry(cal: dict, name: str | None, folder: Path | str | None = None) -> dict:
    """The band.json entry (detector, band, bins, onset, smoother, change, name) for the detector ``name`` (None: the
    default). The change channel reads images, not a score, so one top-level ``change`` entry serves every detector
    that has none of its own. A ValueError names the calibrated ones when ``name`` is not among them."""
    default = default_name(cal)
    name = chosen_detector(cal, name)
    base, on = split_variant(name)
    if on is not None:
        if not cal.get("change"):
            where = f"{folder}: " if folder is not None else ""
            raise ValueError(f"{where}{name}: the folder has no change channel to attach or remove")
        entry = detector_entry(cal, base, folder)
        return {**entry, "name": name, "change": cal["change"] if on else None}
    if name == default:
        return {"name": default, "detector": cal.get("score"), "band": cal["band"], "bins": cal["bins"],
                "onset": cal.get("onset"), "smoother": cal.get("smoother"), "change": cal.get("change"),
                **({"rise": cal["rise"]} if cal.get("rise") else {})}
    if name in cal.get("detectors", {}):
        return {"name": name, "change": cal.get("change"), **cal["detectors"][name]}
    where = f"{folder}: " if folder is not None else ""
    raise ValueError(f"{where}no calibrated detector {name!r} (calibrated: {', '.join(calibrated_names(cal))}); "
                     f"fit it with `infer-bt calibrate --detector {name}`")


MAX_MODEL_FILE_BYTES = 2_000_000_000  # the shipped checkpoints are under 3 MB


def _check_archive(path: Path) -> None:
    """A torch checkpoint or an .npz is a zip archive: a regular file of sane size, complete, with every member's
    checksum right (a link to a device is refused before it is opened)."""
    st = stat_or_none(path)
    if st is None or not stat.S_ISREG(st.st_mode):
        raise ModelFolderError(f"{path}: not a regular file (a device, a pipe, a folder or a dangling link)")
    if st.st_size > MAX_MODEL_FILE_BYTES:
        raise ModelFolderError(f"{path}: {st.st_size:,} bytes, larger than any model file")
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as e:
        raise ModelFolderError(f"{path}: damaged or not a model file ({e})") from None
    if bad is not None:
        raise ModelFolderError(f"{path}: damaged (member {bad} fails its checksum)")


def detector_files(detector: dict | None) -> list[str]:
    """The files beside band.json that a detector entry reads (the patch arrays, the proximity net)."""
    d = detector if isinstance(detector, dict) else {}
    return [f for f in (d.get("file"), (d.get("proximity") or {}).get("file")) if isinstance(f, str)]


def _check_file(folder: Path, f: str) -> None:
    if not os.path.isfile(folder / f):
        raise ModelFolderError(f"{folder} lacks {f} (band.json's score reads it)")
    _check_archive(folder / f)


def check_detector(folder: Path, cal: dict, name: str | None, skip: list[str] | tuple = ()) -> dict:
    """The entry of the calibrated detector ``name`` (None: the folder's default) in ``cal`` (as `read_calibration`
    returns it: every entry already checked for sense), with the files it reads (but those in ``skip``, already
    checked) whole. Returns the entry (`detector_entry`).

    Raises:
        ModelFolderError: an unknown name (listing the calibrated ones), a bad entry, or a missing or damaged file.
    """
    try:
        entry = detector_entry(cal, name, folder)
    except (KeyError, TypeError, ValueError) as e:
        raise ModelFolderError(str(e)) from None
    for f in detector_files(entry["detector"]):
        if f not in skip:
            _check_file(folder, f)
    return entry


def check_folder(folder: Path, detector: str | None = None) -> dict:
    """Everything a policy load will read, checked without torch: the files are there and whole, and the calibration
    (the folder's default detector's, and ``detector``'s when named) is finite. Returns the calibration (band.json).

    Raises:
        ModelFolderError: naming the file and what is wrong with it.
    """
    missing = missing_files(folder)
    if missing:
        raise ModelFolderError(f"{folder} lacks {' and '.join(missing)}")
    cal = read_calibration(folder)
    _check_file(folder, "policy.pt")
    if os.path.lexists(folder / "ranges.pt"):  # optional: the guard's free-space net
        _check_archive(folder / "ranges.pt")
    default = check_detector(folder, cal, None)
    if detector is not None:
        check_detector(folder, cal, detector, skip=detector_files(default["detector"]))
    return cal
