"""What the commands share: checking inputs and outputs before the work starts, and reading a mission, a dataset,
a model or a ``--set`` from the options, each bad value one line naming its option (exit 2)."""

from __future__ import annotations

import os
from pathlib import Path

from ..output_files import check_output, write_atomic
from ..specfile import SpecError
from .app import bad_input


def check_outputs(inputs, force: bool = False, **paths: Path | None) -> dict[str, Path | None]:
    """Check every output path before the work starts (`check_output`: writable, a regular file, none of the inputs
    nor the package's files, no link without ``force``; no two alike). Returns each option's path to write (a link's
    target with ``force``)."""
    seen: dict[str, str] = {}
    checked: dict[str, Path | None] = {}
    inputs = tuple(inputs)
    for option, path in paths.items():
        checked[option] = None
        if path is None:
            continue
        flag = "--" + option.replace("_", "-")
        checked[option] = check_output(path, flag, inputs, force)
        key = str(checked[option].resolve())
        if key in seen:
            bad_input(f"{path}: given to both {seen[key]} and {flag}")
        seen[key] = flag
    return checked


def dataset(path: Path, option: str = "--data") -> dict:
    """A dataset folder's manifest (`read_manifest`: bounded, its shape checked); bad input naming the option."""
    from ..data.episodes import read_manifest

    if not os.path.isfile(path / "manifest.json"):
        bad_input(f"{option}: {path}: not a dataset (no manifest.json); make one with `infer-bt collect`")
    try:
        return read_manifest(path)
    except ValueError as e:
        bad_input(f"{option}: {e}")


def write_or_report(path: Path, data: bytes | str) -> None:
    """`write_atomic`, with a write that fails (a full disk) reported as bad output: one line naming the path."""
    try:
        write_atomic(path, data)
    except OSError as e:
        bad_input(f"{path}: cannot write: {e.strerror or e}")


def mission_inputs(mission, tree: str | None = None) -> list[Path]:
    """Every file a run of ``mission`` reads: the mission file, its tree (or ``tree``), every file of its model
    folder; outputs may be none of them."""
    from ..bt.tree_source import find_tree
    from ..ood.model_folder import policy_folder
    from ..specfile import stat_or_none

    files = [Path(mission._source[0])] if mission._source[0] else []
    try:
        files.append(find_tree(tree or mission.tree))
    except SpecError:
        pass  # reported by the tree check, at its line
    folder = policy_folder(mission.policy)
    st = stat_or_none(folder)
    if st is not None and folder.is_dir():
        files += [f for f in sorted(folder.iterdir())[:1000] if f.is_file()]
    return files


BATCH_HELP = ("runs advanced together in lockstep in each worker, their policy steps in one batched forward (1: one "
              "at a time); the same results as serial runs (docs/throughput.md)")
BATCH_INVARIANT_HELP = ("with --batch: step each run alone, which gives the serial runs' numbers on any CPU (slower; a "
                        "batched step gives them on the CPUs it was tested on)")

FORCE_HELP = ("write an output through a symbolic link to a regular file you own (outputs are never the command's inputs "
              "or the package's files)")


def one_of(option: str, value: str, allowed) -> str:
    """Bad input (exit 2) unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        bad_input(f"{option}: {value!r} is not one of {', '.join(allowed)}")
    return value


def with_detector(mission, detector: str | None = None):
    """The mission with ``detector`` (None: its own, else its model folder's default) in its ``detector`` field, so
    tables say which detector ran; a name the folder has not calibrated is bad input naming the option. A detector
    swapped in for the mission's own brings the tree parameters its band.json records as tuned for it (`infer-bt
    tune-detection`) over the mission's: a mission's values are tuned for its own detector. Apply ``--set`` after."""
    from ..ood.model_folder import (
        ModelFolderError,
        calibrated_names,
        chosen_detector,
        detector_names,
        policy_folder,
        read_calibration,
    )

    try:
        cal = read_calibration(policy_folder(mission.policy))
    except (ModelFolderError, OSError):
        return mission  # check_policy reports the policy field
    names = detector_names(cal)
    name = chosen_detector(cal, detector, mission.detector)
    if name not in names and detector is None:
        return mission  # the mission's own field: check_policy reports it at its line
    if name not in names:
        plain = calibrated_names(cal)
        bad_input(f"--detector: model {mission.policy!r} has no calibrated detector {detector!r} (calibrated: "
                  f"{', '.join(plain)}" + ("; each also with +change or -change" if len(names) > len(plain) else "")
                  + ")")
    tuned = _tuned_parameters(cal, name) if name != chosen_detector(cal, mission.detector) else {}
    if tuned:
        mission = with_settings(mission, [f"{k}={v}" for k, v in tuned.items()],
                                where=f"{policy_folder(mission.policy) / 'band.json'}: tree_parameters.{name}")
    return mission.model_copy(update={"detector": name})


def _tuned_parameters(cal: dict, name: str) -> dict:
    """The tree parameters band.json records as tuned for detector ``name`` (`infer-bt tune-detection`), else for
    the detector it is a change variant of."""
    from ..ood.model_folder import split_variant

    params = cal.get("tree_parameters") or {}
    return params.get(name) or params.get(split_variant(name)[0]) or {}


def runs_by_default(mission, policy: str) -> bool:
    """Whether ``eval`` runs a built-in scenario mission by default with ``policy``: an infeasible goal only with a
    goal-conditioned policy, and placed dead ends and clutter only with a path follower (the paper's GNM protocol:
    for an image goal, a blocked path is an infeasible goal)."""
    from ..ood.model_folder import is_goal_conditioned

    types = {f.type for f in mission.failures}
    if is_goal_conditioned(policy):
        return not types & {"dead_end", "local_minimum"}
    return "infeasible_goal" not in types


def with_settings(mission, settings: list[str], where: str = "--set"):
    """The mission with ``KEY=VALUE`` settings over its recovery section, and over its detection section for the
    tunables declared there (``n_consecutive``), checked as the file's would be: a bad key or value is bad input
    naming the option."""
    import pydantic
    import yaml

    from ..mission.schema import DetectionSpec, RecoverySpec
    from ..tree_parameters import PARAMETERS
    from ..yaml_core_schema import load_value

    given = {"recovery": mission.recovery.model_dump(exclude_unset=True),
             "detection": mission.detection.model_dump(exclude_unset=True)}
    for item in settings:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            bad_input(f"{where} {item}: give KEY=VALUE (e.g. --set memory_radius_m=0)")
        section = PARAMETERS[key].section if key in PARAMETERS else "recovery"
        try:
            given[section][key] = load_value(value)
        except (yaml.YAMLError, RecursionError) as e:
            problem = getattr(e, "problem", None) or (str(e).splitlines() or [type(e).__name__])[0]
            bad_input(f"{where} {key}: {value!r} is not a value ({problem})")
    try:
        recovery = RecoverySpec.model_validate(given["recovery"])
        detection = DetectionSpec.model_validate(given["detection"])
    except pydantic.ValidationError as e:
        err = e.errors()[0]
        bad_input(f"{where} {'.'.join(map(str, err['loc']))}: {err['msg'].replace('Value error, ', '')}")
    return mission.model_copy(update={"recovery": recovery, "detection": detection})


def mission_arg(target: str, style: str | None = None):
    """A mission file (a path always wins), a built-in mission by name, or a built-in world as a one-leg mission."""
    from ..mission.schema import BUILTIN_WORLDS, builtin_mission, load_mission
    from ..shipped import MISSION_SUFFIXES, missions, resolve
    from ..sim.style import STYLES

    if style is not None and style not in STYLES:
        bad_input(f"--style: unknown style {style!r}; known: {', '.join(STYLES)}")
    path = resolve(target, "mission", MISSION_SUFFIXES)
    if path is None:
        if target in BUILTIN_WORLDS:
            return builtin_mission(target, style or "campus")
        bad_input(f"{target}: no such file, built-in mission ({', '.join(missions())}) or built-in world "
                   f"({', '.join(BUILTIN_WORLDS)})")
    if not os.path.lexists(path):
        bad_input(f"{path}: no such file")
    mission = load_mission(path)
    if style:
        mission.world.style = style
    return mission


def load_policy_arg(model: str, detector: str | None = None):
    """The policy a command's --model names (with its calibrated ``detector``), with the measured thread settings
    held (`hold_threads`)."""
    from ..ood.model_folder import ModelFolderError, check_folder, missing_files, policy_folder
    from ..ood.policy import OODAwarePolicy
    from ..threads import hold_threads

    hold_threads()

    folder = policy_folder(model)
    for f in missing_files(folder)[:1]:
        bad_input(f"{folder}: no {f} (train with `infer-bt train`, then `infer-bt calibrate`)")
    try:
        check_folder(folder, detector)
    except ModelFolderError as e:
        bad_input(f"--detector: {e}" if detector else str(e))
    return OODAwarePolicy.load(model, detector)
