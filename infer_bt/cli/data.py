"""Worlds and data: ``preview`` a mission's cameras and maps, ``collect`` demonstrations or rollouts."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ..output_files import check_output_folder
from ..signals import graceful
from ..sim.render import CameraRig
from .app import app, bad_input, console, out, say, show
from .inputs import (
    FORCE_HELP,
    check_outputs,
    load_policy_arg,
    mission_arg,
    mission_inputs,
    one_of,
    write_or_report,
)


@app.command()
def preview(
    target: str = typer.Argument(..., help="a mission or world YAML file, or a built-in world: corridor, plaza, park, campus"),
    out_png: Path = typer.Option(..., "--out", help="PNG to write"),
    seed: Optional[int] = typer.Option(None, min=0, max=2**32 - 1, help="world seed (default: the mission's)"),
    at_m: float = typer.Option(0.0, "--at-m", help="route distance to put the robot at"),
    style: Optional[str] = typer.Option(None, help="override the world's style"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Render the cameras side by side above a local and a whole-route top-down map."""
    from ..sim.preview import png_bytes, preview_image

    mission = mission_arg(target, style)
    if not 0 <= at_m <= mission.world.length_m:
        bad_input(f"--at-m: {at_m:g} is not on the route (0 to {mission.world.length_m:g} m)")
    out_png = check_outputs(mission_inputs(mission), force, out=out_png)["out"]
    img = preview_image(mission, mission.seed if seed is None else seed, at_m)
    write_or_report(out_png, png_bytes(img))
    show(f"wrote {out_png} ({img.shape[1]}x{img.shape[0]})")


@app.command()
def collect(
    out_dir: Path = typer.Option(..., "--out", help="dataset folder (created; an interrupted one is resumed)"),
    episodes: int = typer.Option(..., min=1, help="number of episodes"),
    seed: int = typer.Option(..., min=0, max=2**32 - 1, help="base seed: fixes every world, pedestrian and noise draw"),
    style: Optional[str] = typer.Option(None, help="one style for all episodes (default: familiar styles, seeded)"),
    split: str = typer.Option("train", help="train | calibration | test (separate seed streams)"),
    steps: int = typer.Option(300, min=10, help="control periods per episode (10 Hz)"),
    width: int = typer.Option(CameraRig.width, help="camera width (px)"),
    height: int = typer.Option(CameraRig.height, help="camera height (px)"),
    camera_height: float = typer.Option(CameraRig.height_m, "--camera-height", help="camera height above the floor (m)"),
    cameras: int = typer.Option(CameraRig.cameras, "--cameras", help="cameras side by side: 3 (left, middle, right) "
                                "or 1 (one forward camera; its image's left, middle and right columns are the bins)"),
    fov: float = typer.Option(CameraRig.fov_deg, "--fov", min=20.0, max=300.0, help="the cameras' horizontal field "
                              "of view together (degrees; one camera: its own)"),
    driver: str = typer.Option("expert", help="expert (demonstrations) or policy (rollouts of --model, for calibration)"),
    model: str = typer.Option("default", help="with --driver policy: `default` or a model folder"),
    depth: bool = typer.Option(False, "--depth", help="also store per-cell inverse depth labels (for training with "
                                                      "depth_weight > 0: an auxiliary proximity head)"),
    workers: int = typer.Option(1, min=1, help="local worker processes recording episodes (the same dataset for any "
                                "number)"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads per worker"),
    goals: Optional[float] = typer.Option(None, "--goals", min=0.5, max=20.0, help="also store each route's goal "
                                          "chain: centreline views every this many metres (to train a gnm policy)"),
    corridor_turns: Optional[int] = typer.Option(None, "--corridor-turns", min=0, max=20, help="give every corridor "
                                                 "episode this many 90° corners, as many as its length holds "
                                                 "(default: seeded, 0 up to that many)"),
) -> None:
    """Collect expert demonstrations (DART noise on the executed action, clean labels), or rollouts of a trained policy
    (`--driver policy`): the deployed policy's own nominal trajectories, to calibrate its band on."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    from ..data.collect import SPLIT_STREAM
    from ..data.collect import collect as do_collect
    from ..ood.policy import shared_policy
    from ..sim.render import CAMERA_COUNTS, CameraRig
    from ..sim.style import STYLES

    one_of("--split", split, tuple(SPLIT_STREAM))
    if cameras not in CAMERA_COUNTS:
        bad_input(f"--cameras: {cameras} is not one of {', '.join(map(str, CAMERA_COUNTS))}")
    one_of("--driver", driver, ("expert", "policy"))
    check_output_folder(out_dir, "--out")
    policy = None
    if driver == "policy":
        policy = load_policy_arg(model)
    if style is not None and style not in STYLES:
        bad_input(f"--style: unknown style {style!r}; known: {', '.join(STYLES)}")
    with Progress(TextColumn("collect"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[frames]} frames"),
                  TimeRemainingColumn(), console=console, transient=False) as bar:
        task = bar.add_task("collect", total=episodes, frames=0)
        frames = [0]

        def tick(i, entry):
            frames[0] += entry["frames"]
            bar.update(task, advance=1, frames=frames[0])

        rig = policy.model.cfg.rig() if policy else CameraRig(width=width, height=height, height_m=camera_height,
                                                              fov_deg=fov, cameras=cameras)
        try:
            with graceful():  # Ctrl-C and SIGTERM stop between episodes: the finished ones are kept
                manifest = do_collect(out_dir, episodes, seed, split=split, style=style, steps=steps, rig=rig,
                                      on_episode=tick, policy=policy, driver=f"policy:{model}", load_policy=shared_policy, depth=depth,
                                      workers=workers, threads=threads, goals_every_m=goals,
                                      corridor_turns=corridor_turns)
        except ValueError as e:
            bad_input(str(e))
        except KeyboardInterrupt as e:
            say(f"{e or 'interrupted'}: {out_dir} keeps the finished episodes; run the same command to resume")
            raise typer.Exit(143 if "SIGTERM" in str(e) else 130) from None
    out.print(f"{out_dir}: {manifest['counts']['episodes']} episodes, {manifest['counts']['frames']} frames")
