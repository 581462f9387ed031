"""Each detector's own ``n_consecutive``, chosen from a dev-seed sweep of `infer-bt eval` runs.

A tree's detection debounce is tuned for the detector it ran with. Comparing detectors fairly means giving each
its own value, picked by the same rule on the same dev runs, and then reporting them all on test seeds:

    infer-bt eval MISSIONS --trees infer --detector A,B,… --set n_consecutive=3 --json n3.json
    infer-bt eval MISSIONS --trees infer --detector A,B,… --set n_consecutive=3 --without-failures --json n3n.json
    … the same for each value …
    infer-bt tune-detection 3=n3.json,n3n.json 4=n4.json,n4n.json 6=n6.json,n6n.json --write MODEL

The rule: a detector's score at a value is its handled runs (a failure handled; a nominal run, from `eval
--without-failures`, completed) less its runs with a false detection; the highest score wins; a tie goes to the
missions' own value (``prefer``), then to the larger value (fewer false alarms). Test-split files are refused: a
value read from test runs would make them dev runs.
"""
from __future__ import annotations

from dataclasses import dataclass, field


class TuningError(ValueError):
    """A sweep file that cannot be used (its split, its runs or its settings), with the file named."""


@dataclass
class Choice:
    """One detector's sweep: per value, (handled, runs with a false detection, runs); and the value chosen."""

    detector: str
    by_value: dict[int, tuple[int, int, int]] = field(default_factory=dict)
    chosen: int | None = None

    def score(self, value: int) -> int:
        handled, false, _ = self.by_value[value]
        return handled - false


def _check_file(value: int, label: str, data: dict) -> None:
    """One eval JSON: a dev split, with its ``n_consecutive`` setting (when it records one) equal to ``value``."""
    if data.get("split") != "dev":
        raise TuningError(f"{label}: a {data.get('split')!r}-split eval; tune on dev seeds only (eval --split dev)")
    if not isinstance(data.get("runs"), list) or not data["runs"]:
        raise TuningError(f"{label}: no runs (write it with `infer-bt eval --json`)")
    for item in data.get("settings") or []:
        key, _, v = str(item).partition("=")
        if key.strip() == "n_consecutive" and v.strip() != str(value):
            raise TuningError(f"{label}: its runs set n_consecutive={v.strip()}, not {value}")


def _runs(files: list[tuple[str, dict]], tree: str) -> list[dict]:
    return [r for _, data in files for r in data["runs"] if r["tree"] == tree and r.get("score")]


def _key(r: dict) -> tuple:
    return r["mission"], r["seed"], r.get("detector"), r["score"].get("type")


def choose(sweep: dict[int, list[tuple[str, dict]]], tree: str = "infer", prefer: int = 4) -> list[Choice]:
    """Each detector's value by the module's rule.

    Args:
        sweep: value → its files, each (the file's label, its parsed eval JSON).
        tree: the tree whose runs are read.
        prefer: the value a tie goes to (the missions' own).

    Returns:
        One Choice per detector, in the order the first file lists them.

    Raises:
        TuningError: a file is from the test split, sets another value, or one value's runs (mission, seed,
            detector, failure) differ from another's.
    """
    if len(sweep) < 2:
        raise TuningError("give at least two VALUE=FILE sweeps to choose between")
    first = None
    for value, files in sweep.items():
        for label, data in files:
            _check_file(value, label, data)
        keys = sorted(map(_key, _runs(files, tree)), key=repr)
        if not keys:
            raise TuningError(f"{files[0][0]}: no runs of tree {tree!r}")
        if first is not None and keys != first[1]:
            raise TuningError(f"{', '.join(f[0] for f in files)}: its runs (missions, seeds, detectors) differ from "
                              f"{first[0]}'s")
        first = first or (", ".join(f[0] for f in files), keys)
    order = list(dict.fromkeys(r.get("detector") for r in _runs(next(iter(sweep.values())), tree)))
    choices = {d: Choice(d) for d in order}
    for value, files in sorted(sweep.items()):
        runs = _runs(files, tree)
        for d in order:
            mine = [r for r in runs if r.get("detector") == d]
            handled = sum(bool(r["score"].get("handled")) for r in mine)
            false = sum(bool(r["score"].get("false_detections")) for r in mine)
            choices[d].by_value[value] = (handled, false, len(mine))
    for c in choices.values():
        c.chosen = max(c.by_value, key=lambda v: (c.score(v), v == prefer, v))
    return list(choices.values())


def provenance(sweep: dict[int, list[tuple[str, dict]]], tree: str, prefer: int = 4) -> str:
    """What the chosen values were tuned on, as band.json records it."""
    runs = _runs(next(iter(sweep.values())), tree)
    missions = sorted({r["mission"] for r in runs})
    failing, nominal = (any(bool(r["score"].get("type")) == f for r in runs) for f in (True, False))
    runs_of = " with and without their failures" if failing and nominal else "" if failing else " without their failures"
    seeds = sorted({r["seed"] for r in runs})
    values = ", ".join(str(v) for v in sorted(sweep))
    return (f"n_consecutive in {values}, tree {tree}, dev seeds {seeds[0]}-{seeds[-1]} of {', '.join(missions)}"
            f"{runs_of}; "
            f"score = handled - runs with a false detection, ties to {prefer} then the larger (infer-bt tune-detection)")


def write_tree_parameters(folder, choices: list[Choice], tuned_on: str):
    """Record each detector's chosen ``n_consecutive`` in ``folder``'s band.json (`calibrate.record_tree_parameters`).
    A run that swaps a detector in (``--detector``) takes it over its mission's value (`cli.inputs.with_detector`).
    Returns the band.json path."""
    from ..training.calibrate import record_tree_parameters

    return record_tree_parameters(folder, {c.detector: {"n_consecutive": c.chosen} for c in choices}, tuned_on)
