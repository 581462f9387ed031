"""Calibration: every registered detector's band, onset and change channels and bins into a model folder."""

from __future__ import annotations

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


@app.command()
def calibrate(
    model: Path = typer.Option(..., help="folder with policy.pt (from `infer-bt train`)"),
    data: Path = typer.Option(..., help="nominal calibration dataset (collect --split calibration)"),
    detector: str = typer.Option(CAL.detector, "--detector", "--score", help="the folder's default detector: proximity (patch "
                                 "+ the proximity net's nearness; needs proximity.pt in --model), patch (per-cell "
                                 "Gaussians of the encoder features), mahalanobis (of mu) or vib_kl (the paper's KL); "
                                 "every one is fitted and can drive a run (run --detector); auto: proximity when "
                                 "proximity.pt is there, else patch"),
    alpha: float = typer.Option(CAL.alpha, min=0.001, max=0.5, help="significance level"),
    chunk: int = typer.Option(CAL.T, "--chunk", min=5, help="T: calibration window length in steps"),
    onset_alpha: float = typer.Option(CAL.onset_alpha, min=0.0, max=0.5, help="significance level of the onset channel (the score "
                                      "over the median of its last --onset-history ticks; catches sudden onsets under "
                                      "the band); the detector's nominal false-alarm rate is at most alpha + this; 0: off"),
    onset_history: int = typer.Option(CAL.onset_history, min=1, help="ticks the onset channel's recent level is the median of"),
    onset_source: str = typer.Option(CAL.onset_source, help="what the onset ratio is taken of: score (the detector's "
                                      "own) or patch (its appearance part, for the proximity detector)"),
    change_alpha: float = typer.Option(CAL.change_alpha, min=0.0, max=0.5, help="significance level of the change "
                                       "channel (what the previous frame, shifted by the robot's motion, cannot "
                                       "explain: something that appeared within a tick); 0: off"),
    change_data: Optional[Path] = typer.Option(None, help="fit the change channel's band on this dataset instead: the "
                                               "policy's own nominal rollouts (`collect --driver policy --model "
                                               "MODEL`), whose frames change as the deployed robot's do (shipped)"),
    change_hold: int = typer.Option(CAL.change_hold, min=1, help="ticks the change channel stays OOD after its score "
                                    "passed the bound (at least the missions' detection.n_consecutive)"),
    debounce: int = typer.Option(CAL.debounce, min=1, max=50, help="fit the bands for a detector that waits for this many "
                                 "consecutive ticks outside a bound (run missions with detection.n_consecutive at "
                                 "least this; the shipped trees wait 3); 1: every tick outside is an alarm (the "
                                 "paper's band)"),
    patch_dims: int = typer.Option(0, min=0, help="feature channels the patch score's per-cell Gaussians keep, drawn "
                                                  "at random with --seed (PaDiM's reduction: fewer is faster; 40 of the "
                                                  "default encoder's 80 lost close-pedestrian detections); 0: all (shipped)"),
    vib_kl_sides: int = typer.Option(CAL.vib_kl_sides, min=1, max=2, help="2: a two-sided band for the paper's KL (it falls for a "
                                     "black frame); 1: the paper's upper band"),
    vib_kl_smoothing: float = typer.Option(CAL.vib_kl_smoothing or 0.0, min=0.0,
                                           help="a Kalman smoother on the paper's KL, as the ratio of its process to "
                                           "measurement variance (smaller: smoother); 0: none"),
    vib_kl_bins: str = typer.Option(CAL.vib_kl_bins, help="the paper's KL heatmap bins: share (each bin's share of the "
                                    "Grad-CAM mass) or otsu (Otsu-binarised Grad-CAM, as the authors' code)"),
    seed: int = typer.Option(CAL.seed, min=0, max=2**32 - 1, help="fixes the C_mu / C_w and held-out splits (and the patch channels)"),
) -> None:
    """Fit every detector the model supports (the paper's baselines too, when `train-baseline` put them in the
    folder), each with its functional conformal band (plain and modulated; the plain one unless the modulated is
    better on held-out episodes), onset channel and heatmap bins; writes band.json (and patch.npz) beside policy.pt.
    The defaults are the shipped model's recipe."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..ood.baselines import load_baselines
    from ..ood.detectors import calibratable, canonical, legacy
    from ..ood.proximity import load_proximity
    from ..policy.train import load_checkpoint
    from ..training.calibrate import calibrate as do_calibrate

    has_proximity = os.path.isfile(model / "proximity.pt")
    detector = canonical(detector)
    one_of("--detector", detector, ("auto", *calibratable()))
    one_of("--onset-source", onset_source, ("score", "patch"))
    one_of("--vib-kl-bins", vib_kl_bins, ("share", "otsu"))
    if not os.path.isfile(model / "policy.pt"):
        bad_input(f"{model}: no policy.pt; train one with `infer-bt train`")
    if detector == "proximity" and not has_proximity:
        bad_input(f"{model}: --detector proximity needs proximity.pt there (`infer-bt train-proximity --out {model}`)")
    dataset(data)
    if change_data is not None:
        dataset(change_data, "--change-data")
    try:
        cfg = CalibrationConfig(detector=detector, alpha=alpha, T=chunk, onset_alpha=onset_alpha,
                                onset_history=onset_history, onset_source=onset_source, change_alpha=change_alpha,
                                change_hold=change_hold, debounce=debounce, seed=seed, patch_dims=patch_dims or None,
                                vib_kl_sides=vib_kl_sides, vib_kl_smoothing=vib_kl_smoothing or None,
                                vib_kl_bins=vib_kl_bins)
    except ValueError as e:
        bad_input(f"calibrate: {e}")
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
        key = legacy(name)
        out.print(f"  {name:12s} {r[key + '_chosen']} band; held-out false-alarm rate: plain "
                  f"{r[key + '_plain_false_alarm_rate']:.3f}, modulated {r[key + '_modulated_false_alarm_rate']:.3f} "
                  f"over {r['n_heldout_windows']} windows (alpha {alpha})")
    if "onset_false_alarm_rate" in r:
        out.print(f"  onset channel held-out false-alarm rate {r['onset_false_alarm_rate']:.3f} (alpha {onset_alpha}); "
                  f"detector (any channel) {r['detector_false_alarm_rate']:.3f}")
    if "change_false_alarm_rate" in r:
        out.print(f"  change channel held-out false-alarm rate {r['change_false_alarm_rate']:.3f} (alpha {change_alpha})")
        if "change_rollout_false_alarm_rate" in r:
            out.print(f"  change channel band fitted on {change_data}; its held-out rollouts' false-alarm rate "
                      f"{r['change_rollout_false_alarm_rate']:.3f}")
    if debounce > 1:
        out.print(f"  an alarm is {debounce} consecutive ticks outside a bound: run missions with "
                  f"detection.n_consecutive >= {debounce}")
