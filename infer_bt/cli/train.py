"""Training: the policy, the proximity and free-space nets, the paper's baselines, and the shipped default model."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from ..output_files import check_output, check_output_folder, write_atomic
from .app import app, bad_input, console, out
from .inputs import (
    dataset,
    one_of,
)


@app.command()
def train(
    data: Path = typer.Option(..., help="training dataset folder (from `infer-bt collect`)"),
    config: Optional[Path] = typer.Option(None, help="YAML with model: and train: sections (defaults otherwise)"),
    out_dir: Path = typer.Option(..., "--out", help="folder for policy.pt and train.json"),
    seed: int = typer.Option(0, min=0, max=2**32 - 1, help="fixes initialisation and batch order"),
    beta: Optional[float] = typer.Option(None, help="override the config's VIB beta"),
    arch: Optional[str] = typer.Option(None, help="override the architecture: dec | inet | gnm (goal-conditioned: "
                                       "needs a dataset collected with --goals)"),
    epochs: Optional[int] = typer.Option(None, help="override the number of epochs"),
    threads: Optional[int] = typer.Option(None, help="override the torch thread count"),
    bottleneck: Optional[str] = typer.Option(None, help="override the bottleneck: fused | per_camera"),
) -> None:
    """Train a VIB policy: behaviour cloning + beta * KL, z sampled in training, z = mu at inference."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ..policy.config import ConfigFile
    from ..policy.train import save_checkpoint
    from ..policy.train import train as do_train

    dataset(data)
    check_output_folder(out_dir, "--out", (data,))
    cf = ConfigFile.load(config)
    if beta is not None:
        cf.model.beta = beta
    if arch is not None:
        cf.model.arch = one_of("--arch", arch, ("dec", "inet", "gnm"))  # type: ignore[assignment]
    if bottleneck is not None:
        cf.model.bottleneck = one_of("--bottleneck", bottleneck, ("fused", "per_camera"))  # type: ignore[assignment]
    if epochs is not None:
        cf.train.epochs = epochs
    if threads is not None:
        cf.train.threads = threads
    if cf.model.arch == "gnm":
        from ..data.episodes import read_manifest
        from ..policy.gnm import GNM_CHANNELS
        from ..policy.train_gnm import train_gnm
        from ..specfile import read_yaml

        if config is None or "channels" not in (read_yaml(config)[0].get("model") or {}):
            cf.model.channels = GNM_CHANNELS  # its coarser feature map, unless the config file says otherwise
        if "goals_every_m" not in read_manifest(data)["config"]:
            bad_input(f"{data}: --arch gnm needs goal chains; collect the dataset with --goals")
        do_train = train_gnm  # noqa: F811 - the same contract: (data, cfg, tcfg, seed, on_step) -> (model, metrics)
    with Progress(TextColumn("epoch {task.fields[epoch]}"), BarColumn(), TextColumn("{task.fields[terms]}"),
                  TimeElapsedColumn(), console=console, disable=not console.is_terminal) as bar:
        task = bar.add_task("train", total=None, epoch=0, terms="")

        def on_step(m: dict) -> None:
            if "epoch_done" in m:
                print(f"epoch {m['epoch']}: loss {m['loss']:.4f} bc {m['bc']:.4f} kl {m['kl']:.1f} "
                              f"val |v| {m.get('val_v_mae', float('nan')):.3f} m/s |w| {m.get('val_omega_mae', float('nan')):.3f} rad/s",
                      file=sys.stderr, flush=True)
                return
            bar.update(task, total=m["steps"], completed=m["step"] + 1, epoch=m["epoch"],
                       terms=f"loss {m['loss']:.4f} bc {m['bc']:.4f} kl {m['kl']:.1f}")

        model, metrics = do_train(data, cf.model, cf.train, seed=seed, on_step=on_step)
    save_checkpoint(out_dir / "policy.pt", model, data, cf.train, seed, metrics)
    write_atomic(out_dir / "train.json", json.dumps(metrics, indent=2))
    out.print(f"wrote {out_dir / 'policy.pt'} ({metrics['train_minutes']:.1f} min, {metrics['frames']} frames)")


@app.command("train-proximity")
def train_proximity_cmd(
    out_dir: Path = typer.Option(..., "--out", help="model folder to write proximity.pt into (beside policy.pt)"),
    episodes: int = typer.Option(200, min=1, help="training-split worlds to render frames in (74 frames each)"),
    epochs: int = typer.Option(16, min=1),
    seed: int = typer.Option(0, min=0, max=2**32 - 1, help="fixes the worlds, the placed objects, the split and the training"),
    threads: int = typer.Option(2, min=1, help="torch threads (results are deterministic for a fixed count)"),
    head: str = typer.Option("conv3", help="the net's head: conv3 (a 3x3 conv; shipped) or pointwise (1x1 convs: "
                                           "faster, better per frame, worse in closed loop)"),
    downsample: int = typer.Option(1, min=1, help="average-pool the camera images by this factor first "
                                                  "(1 lets the net share the policy encoder's conv calls)"),
) -> None:
    """Train the proximity net (per-cell inverse depth from each camera) on frames rendered with random static
    objects near the robot; then `infer-bt calibrate` fits the proximity score from it."""
    from ..ood.proximity import ProximityConfig
    from ..training.proximity import proximity_frames

    one_of("--head", head, ("pointwise", "conv3"))
    one_of("--downsample", str(downsample), ("1", "2", "4"))
    halvings = {1: 0, 2: 1, 4: 2}[downsample]  # each halving of the input drops one stride-2 block: 8-pixel cells stay
    default = ProximityConfig().channels
    channels = default[: len(default) - halvings]
    cfg = ProximityConfig(channels, head=head, downsample=downsample)
    train_cell_depth_net(out_dir / "proximity.pt", proximity_frames, cfg, episodes, epochs, seed, threads)


def train_cell_depth_net(path: Path, frames, cfg, episodes: int, epochs: int, seed: int, threads: int) -> None:
    """Render ``frames(episodes, seed)``, train a `ProximityNet` of ``cfg`` on them (progress bars), write it."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..training.proximity import save_proximity, train_proximity

    check_output_folder(path.parent, "--out")
    check_output(path, "--out")

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  console=console, disable=not console.is_terminal) as bar:
        task = bar.add_task("render", total=episodes, info="")
        images, labels = frames(episodes, seed, on_progress=lambda i, n: bar.update(task, completed=i))
        task = bar.add_task("train", total=epochs, info="")
        net, metrics = train_proximity(images, labels, cfg, epochs=epochs, seed=seed, threads=threads,
                                       on_epoch=lambda m: bar.update(task, completed=m["epoch"],
                                                                     info=f"val mse {m['val_mse']:.4f} corr {m['val_corr']:.3f}"))
    path.parent.mkdir(parents=True, exist_ok=True)
    save_proximity(path, net, metrics, {"episodes": episodes, "seed": seed, "frames": len(images)})
    out.print(f"wrote {path} ({len(images)} frames, {metrics['train_minutes']:.1f} min; "
              f"validation mse {metrics['val_mse']:.4f}, correlation {metrics['val_corr']:.3f})")


@app.command("train-ranges")
def train_ranges_cmd(
    out_dir: Path = typer.Option(..., "--out", help="model folder to write ranges.pt into (beside policy.pt)"),
    episodes: int = typer.Option(200, min=1, help="training-split worlds to render frames in (about 73 frames each)"),
    epochs: int = typer.Option(16, min=1),
    seed: int = typer.Option(0, min=0, max=2**32 - 1, help="fixes the worlds, the poses, the placed objects, the split and the training"),
    threads: int = typer.Option(2, min=1, help="torch threads (results are deterministic for a fixed count)"),
) -> None:
    """Train the free-space net the tree's guard reads on a robot without a range sensor: per-cell inverse depth
    from each camera, at poses off the path centre and turned away from the route (where recoveries put the robot),
    with random static objects near it. Without one, the guard reads the proximity net."""
    from ..ood.proximity import ProximityConfig
    from ..training.ranges import RANGE_CAP, free_space_frames

    train_cell_depth_net(out_dir / "ranges.pt", free_space_frames, ProximityConfig(cap=RANGE_CAP), episodes, epochs,
                          seed, threads)


@app.command("train-baseline")
def train_baseline_cmd(
    kinds: str = typer.Argument(..., help="comma-separated baselines (`infer-bt detectors`: those fitted by "
                                "train-baseline; vae_r and vae_kl share one VAE), or all"),
    data: Path = typer.Option(..., help="the demonstrations the policy was trained on (collect --split train)"),
    out_dir: Path = typer.Option(..., "--out", help="the model folder (beside policy.pt) to write baseline_<net>.pt into"),
    calibration: Optional[Path] = typer.Option(None, help="also calibrate them on this nominal dataset (collect --split "
                                               "calibration) with the folder's own calibration settings, adding "
                                               "their entries to its band.json and leaving the others as they are"),
    epochs: int = typer.Option(8, min=1),
    every: int = typer.Option(3, min=1, help="train on every n-th demonstration frame"),
    seed: int = typer.Option(0, min=0, max=2**32 - 1, help="fixes the initial weights (RND's target too), the batches and the split"),
    threads: int = typer.Option(1, min=1, help="torch threads (results are deterministic for a fixed count)"),
) -> None:
    """Train the paper's external OOD baselines (its Table I) on the policy's demonstrations: a normalising flow
    (zuko's MAF over a PCA embedding), RND on images + action, a convolutional autoencoder and a VAE. Each becomes a
    detector (`--detector NAME` in run, eval and benchmark-ood) once calibrated: pass --calibration, or run
    `infer-bt calibrate`, which fits every baseline found in the folder."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from ..ood.detectors import baselines
    from ..ood.model_folder import ModelFolderError, check_folder
    from ..threads import hold_threads
    from ..training.baselines import BaselineTraining, train_into_folder

    known = baselines()
    names = list(known) if kinds.strip() == "all" else [k.strip() for k in kinds.split(",") if k.strip()]
    for name in names:
        one_of("KINDS", name, known)
    if not names:
        bad_input("KINDS: give at least one baseline")
    dataset(data)
    check_output_folder(out_dir, "--out", (data,))
    if calibration is not None:
        dataset(calibration, "--calibration")
        try:
            check_folder(out_dir)
        except ModelFolderError as e:
            bad_input(f"--out: {e}; calibrate the folder first (`infer-bt calibrate --model {out_dir} --data ...`)")
    hold_threads(threads)
    tasks: dict = {}
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  console=console, disable=not console.is_terminal) as bar:
        def epoch(net: str, m: dict) -> None:
            if net not in tasks:
                tasks[net] = bar.add_task(f"train {net}", total=epochs, info="")
            bar.update(tasks[net], completed=m["epoch"], info=f"val loss {m['val_loss']:.5f}")

        written = train_into_folder(names, data, out_dir, BaselineTraining(epochs=epochs, seed=seed, every=every,
                                                                           threads=threads), on_epoch=epoch)
    for path, metrics in written.values():
        out.print(f"wrote {path} ({metrics['frames']} frames; validation loss {metrics['val_loss'][0]:.5f} → "
                  f"{metrics['val_loss'][-1]:.5f})")
    if calibration is None:
        out.print(f"calibrate them: infer-bt train-baseline ... --calibration DATA, or infer-bt calibrate --model {out_dir}")
        return
    from ..training.calibrate import add_baselines_to_folder, band_choice

    with Progress(TextColumn("calibrate {task.fields[stage]}"), BarColumn(), MofNCompleteColumn(), console=console,
                  disable=not console.is_terminal) as bar:
        task = bar.add_task("calibrate", total=None, stage="")
        done, report, band_json = add_baselines_to_folder(
            out_dir, calibration, names, on_progress=lambda st, i, n: bar.update(task, total=n, completed=i, stage=st))
    for name in done:
        b = band_choice(report, name)
        out.print(f"  {name:8s} {b['chosen']} band; held-out false-alarm rate {b['rate']:.3f}")
    out.print(f"added {', '.join(done)} to {band_json}")


@app.command("build-default")
def build_default_cmd(
    work: Optional[Path] = typer.Option(None, help="working folder for the datasets and the model (resumable; "
                                        "default: data/MODEL)"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="where to put policy.pt and band.json (default: package data)"),
    model: str = typer.Option("default", help="which model: default (the dec path follower, with every detector), "
                              "gnm (the goal-conditioned policy), or paper (the default policy at the paper's beta "
                              "1e-6, not shipped: give --out)"),
) -> None:
    """Rebuild a shipped model from seeded data: collect → train → calibrate (default: about 20 minutes on 2 cores;
    gnm: about 25). `--model paper --out runs/paper` builds the paper-configuration policy instead."""
    from ..build_default import build_default, build_gnm, build_paper
    from ..ood.model_folder import ASSETS

    one_of("--model", model, ("default", "gnm", "paper"))
    if model == "paper" and out_dir is None:
        bad_input("--out: the paper-configuration policy is not shipped; give the folder to build it into")
    build = {"default": build_default, "gnm": build_gnm, "paper": build_paper}[model]
    build(work or Path("data") / model, out_dir or ASSETS / model, log=lambda s: console.print(s, highlight=False))
