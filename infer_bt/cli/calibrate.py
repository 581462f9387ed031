"""Calibration: every registered detector's band, onset and change channels and bins into a model folder."""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Optional

import typer

from ..output_files import check_output_folder
from ..training.calibration_config import CalibrationConfig
from .app import app, bad_input, console, out, say
from .inputs import (
    dataset,
    one_of,
)

CAL = CalibrationConfig()  # the calibrate command's defaults: the shipped recipe's


def _option(f) -> inspect.Parameter:
    """A `CalibrationConfig` field's command-line option, from its one declaration (`calibration_config._setting`)."""
    m = f.metadata
    default = getattr(CAL, f.name)
    if default is None and "none_as" in m:
        default = m["none_as"]
    tp = type(default)
    flags = m.get("option", ("--" + f.name.replace("_", "-"),))
    opt = typer.Option(default, *flags, help=m["help"], min=m.get("ge"), max=m.get("le"))
    return inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=opt, annotation=tp)


def _config(settings: dict) -> CalibrationConfig:
    """The options' values as a `CalibrationConfig` (an option's ``none_as`` value is None); bad input naming the
    option."""
    values = {}
    for f in CalibrationConfig.options():
        v = settings[f.name]
        flag = f.metadata.get("option", ("--" + f.name.replace("_", "-"),))[0]
        if "choices" in f.metadata:
            one_of(flag, v, f.metadata["choices"])
        values[f.name] = None if "none_as" in f.metadata and v == f.metadata["none_as"] else v
    try:
        return CalibrationConfig(**values)
    except ValueError as e:
        bad_input(f"calibrate: {e}")


def calibrate(model: Path, data: Path, change_data: Optional[Path], **settings) -> None:
    """Fit every detector the model supports (the paper's baselines too, when `train-baseline` put them in the
    folder), each with its functional conformal band (plain and modulated; the plain one unless the modulated is
    better on held-out episodes), onset channel and heatmap bins; writes band.json (and patch.npz) beside policy.pt.
    The defaults are the shipped model's recipe."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..ood.baselines import load_baselines
    from ..ood.detectors import calibratable, canonical
    from ..ood.proximity import load_proximity
    from ..policy.train import load_checkpoint
    from ..training.calibrate import band_choice
    from ..training.calibrate import calibrate as do_calibrate

    has_proximity = os.path.isfile(model / "proximity.pt")
    detector = settings["detector"] = canonical(settings["detector"])
    one_of("--detector", detector, ("auto", *calibratable()))
    cfg = _config(settings)
    if not os.path.isfile(model / "policy.pt"):
        bad_input(f"{model}: no policy.pt; train one with `infer-bt train`")
    if detector == "proximity" and not has_proximity:
        bad_input(f"{model}: --detector proximity needs proximity.pt there (`infer-bt train-proximity --out {model}`)")
    dataset(data)
    if change_data is not None:
        dataset(change_data, "--change-data")
    check_output_folder(model, "--model", (data, *((change_data,) if change_data else ())))  # not the package's own
    net, _ = load_checkpoint(model / "policy.pt")
    proximity = load_proximity(model / "proximity.pt") if has_proximity else None
    baselines = load_baselines(model)  # every baseline trained into the folder (`infer-bt train-baseline`)
    with Progress(TextColumn("calibrate {task.fields[stage]}"), BarColumn(), MofNCompleteColumn(), console=console,
                  disable=not console.is_terminal) as bar:
        task = bar.add_task("calibrate", total=None, stage="")
        try:
            result = do_calibrate(net, data, cfg, proximity=proximity,
                                  on_progress=lambda st, i, n: bar.update(task, total=n, completed=i, stage=st),
                                  baselines=baselines, change_data=change_data)
        except ValueError as e:  # too little data for the asked alpha, a detector the model cannot have
            bad_input(f"{data}: {e}")
    written = result.write(model)
    r = result.report
    for name, why in r.get("skipped", {}).items():
        say(f"{data}: {why}; {name} was left out", "yellow", "note: ")
    for channel in ("onset", "change"):
        if f"{channel}_skipped" in r:
            say(f"{data}: {r[channel + '_skipped']}, so the {channel} channel was not calibrated", "yellow", "note: ")
    out.print(f"wrote {written} (default detector {result.default}; calibrated: {', '.join(result.detectors)})")
    for name in result.detectors:
        b = band_choice(r, name)
        out.print(f"  {name:12s} {b['chosen']} band; held-out false-alarm rate: plain {b['plain']:.3f}, modulated "
                  f"{b['modulated']:.3f} "
                  f"over {r['n_heldout_windows']} windows (alpha {cfg.alpha})")
    if "onset_false_alarm_rate" in r:
        out.print(f"  onset channel held-out false-alarm rate {r['onset_false_alarm_rate']:.3f} (alpha {cfg.onset_alpha}); "
                  f"detector (any channel) {r['detector_false_alarm_rate']:.3f}")
    if "change_false_alarm_rate" in r:
        out.print(f"  change channel held-out false-alarm rate {r['change_false_alarm_rate']:.3f} (alpha {cfg.change_alpha})")
        if "change_rollout_false_alarm_rate" in r:
            out.print(f"  change channel band fitted on {change_data}; its held-out rollouts' false-alarm rate "
                      f"{r['change_rollout_false_alarm_rate']:.3f}")
    if cfg.debounce > 1:
        out.print(f"  an alarm is {cfg.debounce} consecutive ticks outside a bound: run missions with "
                  f"detection.n_consecutive >= {cfg.debounce}")


calibrate.__signature__ = inspect.Signature([  # the paths, then one option per CalibrationConfig setting
    inspect.Parameter("model", inspect.Parameter.KEYWORD_ONLY, annotation=Path,
                      default=typer.Option(..., help="folder with policy.pt (from `infer-bt train`)")),
    inspect.Parameter("data", inspect.Parameter.KEYWORD_ONLY, annotation=Path,
                      default=typer.Option(..., help="nominal calibration dataset (collect --split calibration)")),
    inspect.Parameter("change_data", inspect.Parameter.KEYWORD_ONLY, annotation=Optional[Path],
                      default=typer.Option(None, help="fit the change channel's band on this dataset instead: the "
                                           "policy's own nominal rollouts (`collect --driver policy --model MODEL`), "
                                           "whose frames change as the deployed robot's do (shipped)")),
    *(_option(f) for f in CalibrationConfig.options())])
app.command()(calibrate)


@app.command("add-detector")
def add_detector(
    kinds: str = typer.Argument(..., help="comma-separated detector kinds (`infer-bt detectors`), e.g. vib_kl_authors"),
    model: Path = typer.Option(..., help="a calibrated model folder (policy.pt and band.json)"),
    data: Path = typer.Option(..., help="the nominal calibration dataset it was calibrated on"),
) -> None:
    """Fit more detectors into a calibrated model folder with its own settings and episode split, leaving every
    other entry of its band.json as it was (the trained baselines: `train-baseline`)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..training.calibrate import add_detectors_to_folder, band_choice

    names = [k.strip() for k in kinds.split(",") if k.strip()]
    dataset(data)
    if not (model / "band.json").is_file() or not (model / "policy.pt").is_file():
        bad_input(f"--model: {model} is not a calibrated model folder (policy.pt and band.json)")
    check_output_folder(model, "--model")
    with Progress(TextColumn("calibrate {task.fields[stage]}"), BarColumn(), MofNCompleteColumn(), console=console,
                  transient=True) as bar:
        task = bar.add_task("calibrate", total=None, stage="")
        try:
            done, report, band_json = add_detectors_to_folder(
                model, data, names, lambda stage, i, n: bar.update(task, completed=i, total=n, stage=stage))
        except ValueError as e:
            bad_input(str(e))
    for name in done:
        b = band_choice(report, name)
        rule = report.get(f"{name}_rule_false_alarm_rate")
        out.print(f"  {name:15s} {b['chosen']} band; held-out false-alarm rate {b['rate']:.3f}"
                  + (f"; its deployed rule {rule:.3f}" if rule is not None else ""))
    out.print(f"added {', '.join(done)} to {band_json}")
