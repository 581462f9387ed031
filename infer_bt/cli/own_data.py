"""Your own data: ``import-bag`` and ``export-bag`` (ROS 1, ROS 2 sqlite3, MCAP), ``import-gnm`` and ``export-gnm``
(the GNM / ViNT dataset layout), and ``make-route`` (a route folder from one recorded drive)."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path
from typing import Iterator, Optional

import typer

from ..output_files import check_output_folder
from ..signals import graceful
from ..sim.render import CameraRig
from .app import app, bad_input, console, out, say, show
from .inputs import dataset

RIG_HELP = "camera width (px) of the rig the episodes are for (the images are resized to it)"


def _rig(width: int, height: int, fov: float, camera_height: float, cameras: int, model: Optional[str]) -> CameraRig:
    """The rig to import into: a model folder's (``--model``), else the options'."""
    if model is not None:
        from ..ood.model_folder import policy_folder
        from ..policy.train import load_checkpoint

        try:
            cfg = load_checkpoint(policy_folder(model) / "policy.pt")[0].cfg
        except (ValueError, OSError) as e:
            bad_input(f"--model: {e}")
        if cfg.cameras != cameras:
            bad_input(f"--model: {model} has {cfg.cameras} cameras; the import has {cameras}")
        return cfg.rig()
    return CameraRig(width=width, height=height, fov_deg=fov, height_m=camera_height, cameras=cameras)


@contextlib.contextmanager
def _bar(label: str) -> Iterator:
    """A progress bar on stderr, shown from the first report of progress (input refused before any work prints
    its one line alone); yields ``update(phase, done, total)``."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    shown: dict = {}

    def update(phase: str, done: int, total: int) -> None:
        if not shown:
            bar = Progress(TextColumn(label + " {task.fields[phase]}"), BarColumn(), MofNCompleteColumn(),
                           TimeRemainingColumn(), console=console, transient=True)
            bar.start()
            shown.update(bar=bar, task=bar.add_task(label, total=None, phase=""))
        shown["bar"].update(shown["task"], completed=done, total=total, phase=phase)

    try:
        yield update
    finally:
        if shown:
            shown["bar"].stop()


def _topics(option: str, value: str) -> tuple[str, ...]:
    names = tuple(t.strip() for t in value.split(",") if t.strip())
    if not names or not all(t.startswith("/") for t in names):
        bad_input(f"{option}: {value!r}: topic names starting with /, separated by commas")
    return names


@app.command("import-bag")
def import_bag_cmd(
    bag: Path = typer.Argument(..., help="a ROS 1 bag (.bag), a ROS 2 bag folder (sqlite3 or MCAP), or an .mcap file"),
    out_dir: Path = typer.Option(..., "--out", help="dataset folder to write (created; an interrupted import resumes)"),
    cameras: str = typer.Option(..., "--cameras", help="camera topics, left to right, comma-separated (three, or one)"),
    odom: str = typer.Option("/odom", "--odom", help="odometry topic (nav_msgs/Odometry): the poses"),
    cmd: Optional[str] = typer.Option(None, "--cmd", help="command topic (Twist or TwistStamped): the actions "
                                      "(default: the motion between ticks' odometry)"),
    depth: Optional[str] = typer.Option(None, "--depth", help="depth image topics (32FC1 m or 16UC1 mm), one per "
                                        "camera: the proximity labels (inv_depth)"),
    tolerance: float = typer.Option(0.05, "--tolerance", min=0.001, max=0.5, help="a topic's message is taken at a "
                                    "10 Hz tick when its stamp is this near (s); else the tick is a gap, reported"),
    stamp: str = typer.Option("header", "--stamp", help="header (the messages' own stamps) or bag (receive times)"),
    split: str = typer.Option("train", "--split", help="what the dataset is for: train | calibration | test"),
    min_frames: int = typer.Option(10, "--min-frames", min=1, help="runs between gaps shorter than this are left out"),
    width: int = typer.Option(CameraRig.width, help=RIG_HELP),
    height: int = typer.Option(CameraRig.height, help="camera height (px) of the rig"),
    fov: float = typer.Option(CameraRig.fov_deg, "--fov", min=20.0, max=300.0, help="the cameras' horizontal field "
                              "of view together (degrees)"),
    camera_height: float = typer.Option(CameraRig.height_m, "--camera-height", help="camera height above the floor (m)"),
    model: Optional[str] = typer.Option(None, "--model", help="take the rig from this model folder instead"),
) -> None:
    """Import a robot's recording into episodes: images resized to the rig, poses from odometry, actions from the
    commands (or the odometry), on a 10 Hz grid by nearest stamp. Gaps and dropped frames are reported, never
    filled."""
    from ..data.bag_import import BagTopics, import_bag
    from ..data.collect import SPLIT_STREAM

    if split not in SPLIT_STREAM:
        bad_input(f"--split: {split!r} is not one of {', '.join(SPLIT_STREAM)}")
    if stamp not in ("header", "bag"):
        bad_input(f"--stamp: {stamp!r} is not header or bag")
    if not bag.exists():
        bad_input(f"{bag}: no such bag")
    check_output_folder(out_dir, "--out", (bag,))
    cams = _topics("--cameras", cameras)
    if len(cams) not in (1, 3):
        bad_input(f"--cameras: {len(cams)} topics; a rig has three cameras or one")
    topics = BagTopics(cams, _topics("--odom", odom)[0], _topics("--cmd", cmd)[0] if cmd else None,
                       _topics("--depth", depth) if depth else ())
    rig = _rig(width, height, fov, camera_height, len(cams), model)
    try:
        with _bar("import") as update, graceful():
            report = import_bag(bag, out_dir, topics, rig, split=split, tolerance_s=tolerance, stamp=stamp,
                                min_frames=min_frames, on_progress=update)
    except ValueError as e:
        bad_input(str(e))
    except KeyboardInterrupt as e:
        say(f"{e or 'interrupted'}: {out_dir} keeps the finished episodes; run the same command to resume")
        raise typer.Exit(143 if "SIGTERM" in str(e) else 130) from None
    for line in report.lines():
        say(line, "yellow")
    show(f"{out_dir}: {report.episodes} episodes, {report.frames} frames ({report.written} written now); "
         f"{len(report.gaps)} gaps, {sum(map(len, report.dropped.values()))} camera stamp jumps")


@app.command("export-bag")
def export_bag_cmd(
    data: Path = typer.Option(..., "--data", help="dataset folder (collected or imported)"),
    bag: Path = typer.Option(..., "--out", help="bag to write: a .bag file (ros1) or a bag folder (sqlite3, mcap)"),
    fmt: str = typer.Option("mcap", "--format", help="ros1 | sqlite3 | mcap"),
) -> None:
    """Write episodes as a robot's recording (cameras, odometry, commands, depth when the episodes have it), for bag
    tools and for checking an import."""
    from ..data.bag_export import FORMATS, write_bag
    from ..data.episodes import iter_episodes

    dataset(data)
    if fmt not in FORMATS:
        bad_input(f"--format: {fmt!r} is not one of {', '.join(FORMATS)}")
    if bag.exists():
        bad_input(f"--out: {bag} exists already")
    try:
        topics = write_bag(iter_episodes(data), bag, fmt)
    except ValueError as e:
        bad_input(str(e))
    show(f"wrote {bag} ({fmt}): cameras {', '.join(topics.cameras)}, {topics.odom}, {topics.cmd}"
         + (f", depth {', '.join(topics.depth)}" if topics.depth else ""))


@app.command("import-gnm")
def import_gnm_cmd(
    folder: Path = typer.Argument(..., help="a GNM-format dataset: one folder per trajectory (0.jpg, 1.jpg, …, "
                                  "traj_data.pkl)"),
    out_dir: Path = typer.Option(..., "--out", help="dataset folder to write (created; an interrupted import resumes)"),
    hz: float = typer.Option(10.0, "--hz", min=0.5, max=100.0, help="the trajectories' frame rate (their actions "
                             "come from the odometry over 1/hz)"),
    split: str = typer.Option("train", "--split", help="train | calibration | test"),
    width: int = typer.Option(CameraRig.width, help=RIG_HELP),
    height: int = typer.Option(CameraRig.height, help="camera height (px) of the rig"),
    fov: float = typer.Option(90.0, "--fov", min=20.0, max=300.0, help="the camera's horizontal field of view (deg)"),
    camera_height: float = typer.Option(CameraRig.height_m, "--camera-height", help="camera height above the floor (m)"),
    model: Optional[str] = typer.Option(None, "--model", help="take the rig from this (one-camera) model folder"),
) -> None:
    """Import a GNM / ViNT dataset into one-camera episodes (poses as written, actions from the odometry)."""
    from ..data.collect import SPLIT_STREAM
    from ..data.gnm_format import import_gnm

    if split not in SPLIT_STREAM:
        bad_input(f"--split: {split!r} is not one of {', '.join(SPLIT_STREAM)}")
    check_output_folder(out_dir, "--out", (folder,))
    rig = _rig(width, height, fov, camera_height, 1, model)
    try:
        with _bar("import") as update, graceful():
            manifest = import_gnm(folder, out_dir, rig, hz, split, lambda k, n: update("trajectories", k, n))
    except ValueError as e:
        bad_input(str(e))
    except KeyboardInterrupt as e:
        say(f"{e or 'interrupted'}: {out_dir} keeps the finished episodes; run the same command to resume")
        raise typer.Exit(143 if "SIGTERM" in str(e) else 130) from None
    show(f"{out_dir}: {manifest['counts']['episodes']} episodes, {manifest['counts']['frames']} frames")


@app.command("export-gnm")
def export_gnm_cmd(
    data: Path = typer.Option(..., "--data", help="dataset folder (collected or imported)"),
    out_dir: Path = typer.Option(..., "--out", help="GNM dataset folder to write (new or empty)"),
    camera: Optional[int] = typer.Option(None, "--camera", min=0, max=2, help="which camera's frames: 0 left, 1 "
                                         "middle, 2 right (default: the only one, or the middle)"),
) -> None:
    """Write episodes in the GNM / ViNT dataset layout, for the visualnav-transformer training code."""
    from ..data.gnm_format import export_gnm

    dataset(data)
    try:
        with _bar("export") as update:
            n = export_gnm(data, out_dir, camera, lambda k, total: update("trajectories", k, total))
    except ValueError as e:
        bad_input(str(e))
    show(f"wrote {n} trajectories to {out_dir}")


@app.command("make-route")
def make_route_cmd(
    source: Path = typer.Argument(..., help="a dataset folder (one episode of it: --episode), or a bag (every run "
                                  "it gives, in order: one drive)"),
    out_dir: Path = typer.Option(..., "--out", help="route folder to write: route.yaml and views/"),
    every: float = typer.Option(2.0, "--every", min=0.25, max=50.0, help="a goal view every this many metres of the "
                                "drive (a goal-conditioned policy's chain)"),
    half_width: float = typer.Option(1.0, "--half-width", min=0.1, max=50.0, help="the way's half-width around the "
                                     "drive (m)"),
    episode: int = typer.Option(0, "--episode", min=0, help="with a dataset: which episode is the drive"),
    cameras: Optional[str] = typer.Option(None, "--cameras", help="with a bag: its camera topics (see import-bag)"),
    odom: str = typer.Option("/odom", "--odom", help="with a bag: its odometry topic"),
    model: Optional[str] = typer.Option(None, "--model", help="with a bag: resize the views to this model's rig"),
) -> None:
    """Make a route folder from one recorded drive: waypoints in its odometry frame and goal views with their
    poses, which a mission's `route:` names and a goal-conditioned policy follows."""
    from ..data.bag_import import BagTopics, import_bag
    from ..data.episodes import iter_episodes
    from ..mission.route_recording import make_route

    check_output_folder(out_dir, "--out", (source,))
    try:
        if (source / "manifest.json").is_file():
            manifest = dataset(source, "SOURCE")
            if episode >= len(manifest["episodes"]):
                bad_input(f"--episode: {episode}: {source} has {len(manifest['episodes'])} episodes")
            drive = [next(e for i, e in enumerate(iter_episodes(source)) if i == episode)]
        else:
            if cameras is None:
                bad_input("--cameras: a bag's camera topics are needed (or give a dataset folder)")
            cams = _topics("--cameras", cameras)
            rig = _rig(CameraRig.width, CameraRig.height, CameraRig.fov_deg, CameraRig.height_m, len(cams), model)
            with tempfile.TemporaryDirectory() as tmp, _bar("import") as update:
                import_bag(source, Path(tmp) / "drive", BagTopics(cams, odom), rig, on_progress=update)
                drive = list(iter_episodes(Path(tmp) / "drive"))
        made = make_route(drive, out_dir, every, half_width)
    except ValueError as e:
        bad_input(str(e))
    out.print(f"wrote {made.folder / 'route.yaml'}: {made.length_m:.1f} m, {made.waypoints} waypoints, "
              f"{made.views} goal views every {every:g} m (name it in a mission's route:)")
