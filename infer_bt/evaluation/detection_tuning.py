"""Each detector's own ``n_consecutive``, chosen from a dev-seed sweep of `infer-bt eval` runs.

A tree's detection debounce is tuned for the detector it ran with. Comparing detectors fairly means giving each
its own value, picked by the same rule on the same dev runs, and then reporting them all on test seeds:

    infer-bt eval MISSIONS --trees infer --detector A,B,… --set n_consecutive=3 --json n3.json
    … one eval per value …
    infer-bt tune-detection 3=n3.json 4=n4.json 6=n6.json --write

The rule, fixed before any sweep was read: a detector's score at a value is its handled runs over every failure
mission of the sweep, less its runs with a false detection; the highest score wins; a tie goes to the missions'
own value (``prefer``), then to the larger value (fewer false alarms). Test-split files are refused: a value read
from test runs would make them dev runs.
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


def _run_keys(data: dict, tree: str) -> set[tuple]:
    return {(r["mission"], r["seed"], r.get("detector")) for r in data["runs"] if r["tree"] == tree}


def choose(sweep: dict[int, tuple[str, dict]], tree: str = "infer", prefer: int = 4) -> list[Choice]:
    """Each detector's value by the module's rule.

    Args:
        sweep: value → (the file's label, its parsed eval JSON).
        tree: the tree whose runs are read.
        prefer: the value a tie goes to (the missions' own).

    Returns:
        One Choice per detector, in the order the first file lists them.

    Raises:
        TuningError: a file is from the test split, sets another value, or its runs (mission, seed, detector)
            differ from the other files'.
    """
    if len(sweep) < 2:
        raise TuningError("give at least two VALUE=FILE sweeps to choose between")
    keys = None
    for value, (label, data) in sweep.items():
        _check_file(value, label, data)
        k = _run_keys(data, tree)
        if not k:
            raise TuningError(f"{label}: no runs of tree {tree!r}")
        if keys is not None and k != keys[1]:
            raise TuningError(f"{label}: its runs (missions, seeds, detectors) differ from {keys[0]}'s")
        keys = keys or (label, k)
    first = next(iter(sweep.values()))[1]
    order = list(dict.fromkeys(r.get("detector") for r in first["runs"] if r["tree"] == tree))
    choices = {d: Choice(d) for d in order}
    for value, (_, data) in sorted(sweep.items()):
        for d in order:
            runs = [r for r in data["runs"] if r["tree"] == tree and r.get("detector") == d and r.get("score")]
            failing = [r for r in runs if r["score"].get("type")]
            handled = sum(bool(r["score"].get("handled")) for r in failing)
            false = sum(bool(r["score"].get("false_detections")) for r in runs)
            choices[d].by_value[value] = (handled, false, len(runs))
    for c in choices.values():
        c.chosen = max(c.by_value, key=lambda v: (c.score(v), v == prefer, v))
    return list(choices.values())


def provenance(sweep: dict[int, tuple[str, dict]], tree: str, prefer: int = 4) -> str:
    """What the chosen values were tuned on, as band.json records it."""
    data = next(iter(sweep.values()))[1]
    missions = sorted({r["mission"] for r in data["runs"] if r["tree"] == tree})
    seeds = sorted({r["seed"] for r in data["runs"] if r["tree"] == tree})
    values = ", ".join(str(v) for v in sorted(sweep))
    return (f"n_consecutive in {values}, tree {tree}, dev seeds {seeds[0]}-{seeds[-1]} of {', '.join(missions)}; "
            f"score = handled - runs with a false detection, ties to {prefer} then the larger (infer-bt tune-detection)")


def write_tree_parameters(folder, choices: list[Choice], tuned_on: str):
    """Record each detector's chosen ``n_consecutive`` in ``folder``'s band.json (`calibrate.record_tree_parameters`).
    A run that swaps a detector in (``--detector``) takes it over its mission's value (`cli.inputs.with_detector`).
    Returns the band.json path."""
    from ..training.calibrate import record_tree_parameters

    return record_tree_parameters(folder, {c.detector: {"n_consecutive": c.chosen} for c in choices}, tuned_on)
