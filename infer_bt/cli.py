"""The ``infer-bt`` command line.

Exit codes (contract): 0 done (a mission that ended in collision or help_requested is still a finished run),
2 bad input (one line naming file, line and field), 1 internal error.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import NoReturn, Optional

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text
from typer.exceptions import TyperException

from .data.episodes import DatasetError
from .output_files import check_output, check_output_folder, discard_temporaries, write_atomic
from .signals import graceful
from .sim.render import CameraRig
from .specfile import SpecError, printable
from .training.calibration_config import CalibrationConfig
from .tree_parameters import PARAMETERS

app = typer.Typer(
    help="InFeR failure-resilient visual navigation: simulator, policy, behaviour-tree executive.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Benchmarks: print a table, or one JSON object with --json. They never fail on a number.",
                        no_args_is_help=True)
app.add_typer(bench_app, name="bench")
console = Console(stderr=True)
out = Console() if sys.stdout.isatty() else Console(width=160)  # piped to a file: tables are not squeezed to 80 columns


def say(line: str, style: str | None = None, prefix: str = "") -> None:
    """One line on stderr, printed literally: file names and messages may hold ``[``, ``:name:`` or markup, and
    their control characters (NUL, terminal escapes) are shown escaped, never sent raw."""
    console.print(Text.assemble((prefix, style or ""), printable(line)), highlight=False, soft_wrap=True, emoji=False)


def show(line: str) -> None:
    """One line on stdout, printed literally with control characters escaped (names from files and the user)."""
    out.print(Text(printable(line)), highlight=False, soft_wrap=True, emoji=False)


def _bad_input(msg: str) -> NoReturn:
    """Bad input: one line (the file or option first, as every `SpecError` prints) and exit 2."""
    say(msg)
    raise typer.Exit(2)


def _outputs(inputs, force: bool = False, **paths: Path | None) -> dict[str, Path | None]:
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
            _bad_input(f"{path}: given to both {seen[key]} and {flag}")
        seen[key] = flag
    return checked


def _dataset(path: Path, option: str = "--data") -> dict:
    """A dataset folder's manifest (`read_manifest`: bounded, its shape checked); bad input naming the option."""
    from .data.episodes import read_manifest

    if not os.path.isfile(path / "manifest.json"):
        _bad_input(f"{option}: {path}: not a dataset (no manifest.json); make one with `infer-bt collect`")
    try:
        return read_manifest(path)
    except ValueError as e:
        _bad_input(f"{option}: {e}")


def _write_or_report(path: Path, data: bytes | str) -> None:
    """`write_atomic`, with a write that fails (a full disk) reported as bad output: one line naming the path."""
    try:
        write_atomic(path, data)
    except OSError as e:
        _bad_input(f"{path}: cannot write: {e.strerror or e}")


def _mission_inputs(mission, tree: str | None = None) -> list[Path]:
    """Every file a run of ``mission`` reads: the mission file, its tree (or ``tree``), every file of its model
    folder; outputs may be none of them."""
    from .bt.tree_source import find_tree
    from .ood.model_folder import policy_folder
    from .specfile import stat_or_none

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


FORCE_HELP = ("write an output through a symbolic link to a regular file you own (outputs are never the command's inputs "
              "or the package's files)")


def _one_of(option: str, value: str, allowed) -> str:
    """Bad input (exit 2) unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        _bad_input(f"{option}: {value!r} is not one of {', '.join(allowed)}")
    return value


def _with_detector(mission, detector: str | None = None):
    """The mission with ``detector`` (None: its own, else its model folder's default) in its ``detector`` field, so
    tables say which detector ran; a name the folder has not calibrated is bad input naming the option."""
    from .ood.model_folder import ModelFolderError, calibrated_names, canonical_name, policy_folder, read_calibration

    try:
        names = calibrated_names(read_calibration(policy_folder(mission.policy)))
    except (ModelFolderError, OSError):
        return mission  # check_policy reports the policy field
    name = canonical_name(detector or mission.detector or names[0])  # names[0]: the folder's default
    if name not in names and detector is None:
        return mission  # the mission's own field: check_policy reports it at its line
    if name not in names:
        _bad_input(f"--detector: model {mission.policy!r} has no calibrated detector {detector!r} (calibrated: "
                   f"{', '.join(names)})")
    return mission.model_copy(update={"detector": name})


def _runs_by_default(mission, policy: str) -> bool:
    """Whether ``eval`` runs a built-in scenario mission by default with ``policy``: an infeasible goal only with a
    goal-conditioned policy, and placed dead ends and clutter only with a path follower (the paper's GNM protocol:
    for an image goal, a blocked path is an infeasible goal)."""
    from .ood.model_folder import is_goal_conditioned

    types = {f.type for f in mission.failures}
    if is_goal_conditioned(policy):
        return not types & {"dead_end", "local_minimum"}
    return "infeasible_goal" not in types


def _with_settings(mission, settings: list[str]):
    """The mission with ``KEY=VALUE`` settings over its recovery section (checked as the file's would be: a bad key
    or value is bad input naming the option)."""
    import pydantic
    import yaml

    from .mission.schema import RecoverySpec
    from .yaml_core_schema import load_value

    given = mission.recovery.model_dump(exclude_unset=True)
    for item in settings:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            _bad_input(f"--set {item}: give KEY=VALUE (e.g. --set memory_radius_m=0)")
        try:
            given[key.strip()] = load_value(value)
        except (yaml.YAMLError, RecursionError) as e:
            problem = getattr(e, "problem", None) or (str(e).splitlines() or [type(e).__name__])[0]
            _bad_input(f"--set {key.strip()}: {value!r} is not a value ({problem})")
    try:
        recovery = RecoverySpec.model_validate(given)
    except pydantic.ValidationError as e:
        err = e.errors()[0]
        _bad_input(f"--set {'.'.join(map(str, err['loc']))}: {err['msg'].replace('Value error, ', '')}")
    return mission.model_copy(update={"recovery": recovery})


def _mission(target: str, style: str | None = None):
    """A mission file (a path always wins), a built-in mission by name, or a built-in world as a one-leg mission."""
    from .mission.schema import BUILTIN_WORLDS, builtin_mission, load_mission
    from .shipped import MISSION_SUFFIXES, missions, resolve
    from .sim.style import STYLES

    if style is not None and style not in STYLES:
        _bad_input(f"--style: unknown style {style!r}; known: {', '.join(STYLES)}")
    path = resolve(target, "mission", MISSION_SUFFIXES)
    if path is None:
        if target in BUILTIN_WORLDS:
            return builtin_mission(target, style or "campus")
        _bad_input(f"{target}: no such file, built-in mission ({', '.join(missions())}) or built-in world "
                   f"({', '.join(BUILTIN_WORLDS)})")
    if not os.path.lexists(path):
        _bad_input(f"{path}: no such file")
    mission = load_mission(path)
    if style:
        mission.world.style = style
    return mission


@app.command()
def preview(
    target: str = typer.Argument(..., help="a mission or world YAML file, or a built-in world: corridor, plaza, park, campus"),
    out_png: Path = typer.Option(..., "--out", help="PNG to write"),
    seed: Optional[int] = typer.Option(None, min=0, max=2**32 - 1, help="world seed (default: the mission's)"),
    at_m: float = typer.Option(0.0, "--at-m", help="route distance to put the robot at"),
    style: Optional[str] = typer.Option(None, help="override the world's style"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Render the three cameras side by side above a local and a whole-route top-down map."""
    from .sim.preview import preview_image

    mission = _mission(target, style)
    if not 0 <= at_m <= mission.world.length_m:
        _bad_input(f"--at-m: {at_m:g} is not on the route (0 to {mission.world.length_m:g} m)")
    out_png = _outputs(_mission_inputs(mission), force, out=out_png)["out"]
    img = preview_image(mission, mission.seed if seed is None else seed, at_m)
    import cv2

    ok, buf = cv2.imencode(".png", img)
    _write_or_report(out_png, buf.tobytes())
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

    from .data.collect import SPLIT_STREAM
    from .data.collect import collect as do_collect
    from .ood.policy import shared_policy
    from .sim.render import CameraRig
    from .sim.style import STYLES

    _one_of("--split", split, tuple(SPLIT_STREAM))
    _one_of("--driver", driver, ("expert", "policy"))
    check_output_folder(out_dir, "--out")
    policy = None
    if driver == "policy":
        policy = _load_policy(model)
    if style is not None and style not in STYLES:
        _bad_input(f"--style: unknown style {style!r}; known: {', '.join(STYLES)}")
    with Progress(TextColumn("collect"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[frames]} frames"),
                  TimeRemainingColumn(), console=console, transient=False) as bar:
        task = bar.add_task("collect", total=episodes, frames=0)
        frames = [0]

        def tick(i, entry):
            frames[0] += entry["frames"]
            bar.update(task, advance=1, frames=frames[0])

        rig = policy.model.cfg.rig() if policy else CameraRig(width=width, height=height, height_m=camera_height)
        try:
            with graceful():  # Ctrl-C and SIGTERM stop between episodes: the finished ones are kept
                manifest = do_collect(out_dir, episodes, seed, split=split, style=style, steps=steps, rig=rig,
                                      on_episode=tick, policy=policy, driver=f"policy:{model}", load_policy=shared_policy, depth=depth,
                                      workers=workers, threads=threads, goals_every_m=goals,
                                      corridor_turns=corridor_turns)
        except ValueError as e:
            _bad_input(str(e))
        except KeyboardInterrupt as e:
            say(f"{e or 'interrupted'}: {out_dir} keeps the finished episodes; run the same command to resume")
            raise typer.Exit(143 if "SIGTERM" in str(e) else 130) from None
    out.print(f"{out_dir}: {manifest['counts']['episodes']} episodes, {manifest['counts']['frames']} frames")


@app.command()
def run(
    mission_path: str = typer.Argument(..., metavar="MISSION", help="a mission YAML path, a built-in mission "
                                       "(campus_300m, nf1_sensor_failure, …) or a built-in world (corridor, plaza, park, campus)"),
    tree: Optional[str] = typer.Option(None, help="tree to tick: a built-in tree (infer, infer_blind, il_only) or a "
                                       "YAML/XML path; default: the mission's"),
    driver: str = typer.Option("tree", help="who drives: tree (the executive with the mission's policy) or expert "
                               "(the privileged reference driver, no failure handling)"),
    seed: Optional[int] = typer.Option(None, min=0, max=2**32 - 1, help="override the mission's seed"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write the run summary (JSON, atomic)"),
    trace: Optional[Path] = typer.Option(None, help="write one JSON line per tick"),
    preview_png: Optional[Path] = typer.Option(None, "--preview", help="write a map of the run's trajectory"),
    without_failures: bool = typer.Option(False, "--without-failures", help="drop the mission's injected failures"),
    rerun_file: Optional[Path] = typer.Option(None, "--rerun", help="save a Rerun recording (.rrd); open it with `rerun FILE`"),
    rerun_serve: bool = typer.Option(False, "--rerun-serve", help="serve the recording live on localhost (gRPC + web viewer)"),
    rerun_connect: Optional[str] = typer.Option(None, "--rerun-connect", help="stream to a running viewer, e.g. "
                                                "rerun+http://127.0.0.1:9876/proxy"),
    live: bool = typer.Option(False, "--live", help="a live terminal view: tree statuses, leg progress, score vs band, events"),
    quiet: bool = typer.Option(False, help="print nothing but errors"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads (the benchmarks' setting is 1)"),
    detector: Optional[str] = typer.Option(None, help="which of the policy's calibrated detectors drives the tree "
                                           "(proximity: this project's, shipped default; vib_kl: the paper's KL + "
                                           "Grad-CAM; patch; mahalanobis; the paper's baselines flow, rnd, ae, vae_r, "
                                           "vae_kl); default: the mission's, else the model's"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Run a mission in the built-in simulator: tick the behaviour tree at 10 Hz of simulated time, as fast as the
    machine allows, and summarise the run.

    The summary (--json) is written atomically also when the run ends in help_requested, collision, timeout, an
    internal error, or Ctrl-C (aborted; the robot is stopped first). Exit 0 for any finished run, 2 for bad input,
    1 for an internal error.
    """
    _one_of("--driver", driver, ("tree", "expert"))
    if seed is not None and not 0 <= seed < 2**32:
        _bad_input(f"--seed: {seed} is not between 0 and 2^32 - 1")
    mission = _mission(mission_path)
    if without_failures:
        mission = mission.model_copy(update={"failures": []})
    if detector is not None:
        mission = _with_detector(mission, detector)
    paths = _outputs(_mission_inputs(mission, tree), force, json=json_out, trace=trace, preview=preview_png,
                     rerun=rerun_file)
    json_out, trace, preview_png, rerun_file = (paths[k] for k in ("json", "trace", "preview", "rerun"))
    from .threads import hold_threads

    hold_threads(threads)
    trajectory: list = []
    observers: list = []
    runner = None
    if driver == "expert":
        from .mission.expert_run import run_expert

        with graceful():
            rec, robot = run_expert(mission, seed, trace=trace, on_tick=lambda r: trajectory.append(r.pose[:2].copy()))
    else:
        from .mission.runner import MissionRunner, mission_tree

        src, dropped = mission_tree(mission, tree)  # bad input (exit 2) before a recording or a view is opened
        for line in src.warnings:
            say(line, "yellow")
        if dropped:
            say(f"{src.path}: tree {src.name!r} does not declare {', '.join(dropped)}; the mission's values for them "
                "are not used", "yellow", "note: ")
        if rerun_file or rerun_serve or rerun_connect:
            from .viz.rerun_log import RerunLogger

            observers.append(RerunLogger(save=rerun_file, serve=rerun_serve, connect=rerun_connect))
            for kind, url in observers[-1].urls.items():
                out.print(f"Rerun {kind}: {url}")
        if live:
            from .viz.live import LiveView

            observers.append(LiveView(console=out))
        runner = MissionRunner(mission, tree, seed, trace=trace, observers=observers, source=(src, dropped))
        with graceful(runner.request_stop):
            rec, robot = runner.run(), runner.robot
        trajectory = [p[:2] for p in rec.track["pose"]]
    summary = rec.as_dict()
    # what could not be written (a disk that filled during the run) is reported after every other output is written
    recorder = next((o for o in observers if hasattr(o, "save_path")), None)
    failed = [(p, w.error) for p, w in ((trace, getattr(runner, "writer", None)), (rerun_file, recorder))
              if w is not None and w.error]

    def draw_preview(path: Path) -> None:
        import cv2
        import numpy as np

        from .sim.preview import run_map

        img = run_map(robot, np.array(trajectory) if trajectory else None)
        write_atomic(path, cv2.imencode(".png", img)[1].tobytes())

    for path, write in ((json_out, rec.write), (preview_png, draw_preview)):
        if path is not None:
            try:
                write(path)
            except OSError as e:
                failed.append((path, f"cannot write: {e.strerror or e}"))
    if not quiet:
        _print_summary(summary)
        if rerun_file and rerun_file not in dict(failed):
            show(f"recording: {rerun_file} — open it with `rerun {rerun_file}`")
        if json_out and json_out not in dict(failed):
            show(f"summary: {json_out} — draw it with `infer-bt plot {json_out} --out run.png`")
    if failed:
        also = f" (also not written: {', '.join(str(p) for p, _ in failed[1:])})" if len(failed) > 1 else ""
        _bad_input(f"{failed[0][0]}: {failed[0][1]}{also}")
    if rerun_serve and summary["outcome"] != "error" and not quiet:
        out.print("serving the recording until Ctrl-C")
        try:
            import time

            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    if summary["outcome"] == "error":
        raise typer.Exit(1)


@app.command("eval")
def eval_cmd(
    missions: Optional[list[str]] = typer.Argument(None, help="scenario missions: paths or built-in names (default: "
                                                   "the built-in scenario missions the policy can run: nf1_… nf3_… "
                                                   "for a path follower; for a goal-conditioned policy nf1, nf3 and "
                                                   "nf4_infeasible_goal, the paper's GNM protocol)"),
    trees: str = typer.Option("infer,infer_blind,il_only", help="comma-separated trees to compare"),
    policy: Optional[str] = typer.Option(None, help="run every mission with this policy (a shipped model: default, "
                                         "gnm; or a model folder) instead of the mission's own"),
    seeds: int = typer.Option(10, min=1, help="seeds per mission and tree (the first N of the split's stream)"),
    split: str = typer.Option("dev", help="seed stream: dev (seeds 0.., to tune on) or test (seeds 100000.., to report)"),
    skip: int = typer.Option(0, min=0, help="start this far into the split's stream: seeds not yet run (e.g. --split "
                             "test --skip 60 --seeds 60 runs 100060..100119)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write every run's summary and the table (JSON)"),
    without_failures: bool = typer.Option(False, "--without-failures", help="drop the missions' failures (nominal runs)"),
    workers: int = typer.Option(1, min=1, help="local worker processes (each loads the model once); the results are "
                                "the same for any number"),
    ray: Optional[str] = typer.Option(None, help="run on Ray instead: auto (a running cluster, else a local instance), "
                                      "local, or a cluster address (needs the ray extra: pip install 'infer-bt\\[ray]')"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads per run (the benchmarks' setting is 1)"),
    detector: Optional[str] = typer.Option(None, help="comma-separated detectors to compare, each driving the same "
                                           "trees (proximity, vib_kl, patch, mahalanobis, and the paper's baselines "
                                           "flow, rnd, ae, vae_r, vae_kl: those the missions' model calibrated); "
                                           "default: each mission's own"),
    settings: Optional[list[str]] = typer.Option(None, "--set", help="a tree parameter for every run, KEY=VALUE "
                                                 "(repeatable; a mission's recovery: key, as `infer-bt params` lists "
                                                 "them): e.g. --set memory_radius_m=0 switches the memory off"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Det. SR, Han. SR and time from first detection to recovery / get_help, per failure type and tree (the
    paper's Table II protocol), over seeds of the scenario missions with the mission's policy; and how many runs had a
    false detection (n ticks above the band before any failure took effect). A mission without failures
    (--without-failures) is handled when it completes."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from .evaluation.scenarios import SPLIT_FIRST_SEED, evaluate, table_rows
    from .mission.runner import check_policy, load_policy, mission_tree
    from .shipped import scenario_missions
    from .threads import hold_threads

    _one_of("--split", split, tuple(SPLIT_FIRST_SEED))
    specs = [_mission(str(p)) for p in (missions or scenario_missions())]
    if policy is not None:
        specs = [m.model_copy(update={"policy": policy}) for m in specs]
    if not missions:  # the built-in set for the policy run (--policy, else the shipped default)
        specs = [m for m in specs if _runs_by_default(m, policy or "default")]
    if not specs:
        _bad_input("no missions given, and no built-in scenario missions are installed")
    json_out = _outputs([f for m in specs for f in _mission_inputs(m)], force, json=json_out)["json"]
    if without_failures:
        specs = [m.model_copy(update={"failures": []}) for m in specs]
    if settings:
        specs = [_with_settings(m, settings) for m in specs]
    if detector is not None:
        dets = [d.strip() for d in detector.split(",") if d.strip()]
        if not dets:
            _bad_input("--detector: give at least one detector")
        specs = [_with_detector(m, d) for m in specs for d in dets]
    else:
        specs = [_with_detector(m) for m in specs]
    names = [t.strip() for t in trees.split(",") if t.strip()]
    if not names:
        _bad_input("--trees: give at least one tree")
    for m in specs:  # every (mission, tree) pair is checked before the first run starts
        for t in names:
            src, dropped = mission_tree(m, t)
            check_policy(m, src)
            if dropped:
                say(f"{m._source[0] or m.name}: tree {t!r} does not declare {', '.join(dropped)}; those values are not "
                    "used in its runs", "yellow", "note: ")
    hold_threads(threads)
    policies = ({(m.policy, m.detector): load_policy(m.policy, m) for m in specs} if workers == 1 and ray is None
                else {})
    with Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task("runs", total=len(specs) * len(names) * seeds)
        try:
            result = evaluate(specs, names, seeds, policies, on_run=lambda d: bar.advance(task), split=split,
                              workers=workers, ray=ray, threads=threads, skip=skip)
        except ValueError as e:  # --ray without Ray, or no cluster at the address
            _bad_input(str(e))
    t = Table(title=f"scenario missions · {seeds} {split} seeds (from {result['first_seed']})"
              + (f" · policy {policy}" if policy else ""))
    for c in ("failure", "detector", "tree", "Det. SR", "Han. SR", "time (s)", "false det.", "step (ms)", "outcomes"):
        t.add_column(c)
    for row in table_rows(result):
        t.add_row(*row)
    out.print(t)
    for r in result["runs"]:
        if r["outcome"] == "error":
            say(f"{r['mission']} · {r['tree']} · seed {r['seed']}: {r['reason']}", "red", "run failed: ")
    if json_out:
        _write_or_report(json_out, json.dumps(result, indent=1))


def _sites(s: dict) -> str:
    placed = [f"{x['type']} at {x['at_m']:.0f} m" for x in s.get("sites") or []]
    return f" (placed: {', '.join(placed)})" if placed else ""


def _print_summary(s: dict) -> None:
    t = Table(title=Text(printable(f"{s['mission']} · {s['tree']} · seed {s['seed']}")))
    for c in ("leg", "outcome", "time (s)", "detections", "recovery actions", "recovered"):
        t.add_column(c)
    t0 = 0.0
    for leg in s["legs"]:
        t1 = t0 + leg["time_s"] + 1e-6
        ev = [e for e in s["events"] if t0 - 1e-6 <= e["t_s"] <= t1]
        count = {k: sum(e["kind"] == k for e in ev) for k in ("ood_detected", "recovery_action", "recovered")}
        t.add_row(Text(printable(leg["name"])), leg["outcome"], f"{leg['time_s']:.1f}", str(count["ood_detected"]),
                  ", ".join(e["detail"] for e in ev if e["kind"] == "recovery_action") or "-", str(count["recovered"]))
        t0 = t1
    out.print(t)
    rtf = s["sim_time_s"] / max(s["wall_time_s"], 1e-9)
    out.print(Text.assemble("outcome ", (s["outcome"], "bold"), printable(f" — {s['reason']}" if s["reason"] else "")))
    out.print(f"{s['distance_m']:.1f} m in {s['sim_time_s']:.1f} s simulated, {s['wall_time_s']:.2f} s wall "
              f"({rtf:.0f}x real time); failures reached: {len(s['failures'])}" + _sites(s))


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

    from .policy.config import ConfigFile
    from .policy.train import save_checkpoint
    from .policy.train import train as do_train

    _dataset(data)
    check_output_folder(out_dir, "--out", (data,))
    cf = ConfigFile.load(config)
    if beta is not None:
        cf.model.beta = beta
    if arch is not None:
        cf.model.arch = _one_of("--arch", arch, ("dec", "inet", "gnm"))  # type: ignore[assignment]
    if bottleneck is not None:
        cf.model.bottleneck = _one_of("--bottleneck", bottleneck, ("fused", "per_camera"))  # type: ignore[assignment]
    if epochs is not None:
        cf.train.epochs = epochs
    if threads is not None:
        cf.train.threads = threads
    if cf.model.arch == "gnm":
        from .data.episodes import read_manifest
        from .policy.gnm import GNM_CHANNELS
        from .policy.train_gnm import train_gnm
        from .specfile import read_yaml

        if config is None or "channels" not in (read_yaml(config)[0].get("model") or {}):
            cf.model.channels = GNM_CHANNELS  # its coarser feature map, unless the config file says otherwise
        if "goals_every_m" not in read_manifest(data)["config"]:
            _bad_input(f"{data}: --arch gnm needs goal chains; collect the dataset with --goals")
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
    from .ood.proximity import ProximityConfig
    from .training.proximity import proximity_frames

    _one_of("--head", head, ("pointwise", "conv3"))
    _one_of("--downsample", str(downsample), ("1", "2", "4"))
    halvings = {1: 0, 2: 1, 4: 2}[downsample]  # each halving of the input drops one stride-2 block: 8-pixel cells stay
    default = ProximityConfig().channels
    channels = default[: len(default) - halvings]
    cfg = ProximityConfig(channels, head=head, downsample=downsample)
    _train_cell_depth_net(out_dir / "proximity.pt", proximity_frames, cfg, episodes, epochs, seed, threads)


def _train_cell_depth_net(path: Path, frames, cfg, episodes: int, epochs: int, seed: int, threads: int) -> None:
    """Render ``frames(episodes, seed)``, train a `ProximityNet` of ``cfg`` on them (progress bars), write it."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from .training.proximity import save_proximity, train_proximity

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
    from .ood.proximity import ProximityConfig
    from .training.ranges import RANGE_CAP, free_space_frames

    _train_cell_depth_net(out_dir / "ranges.pt", free_space_frames, ProximityConfig(cap=RANGE_CAP), episodes, epochs,
                          seed, threads)


@app.command("train-baseline")
def train_baseline_cmd(
    kinds: str = typer.Argument(..., help="comma-separated baselines: flow, rnd, ae, vae_r, vae_kl (vae_r and vae_kl "
                                "share one VAE), or all"),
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

    from .ood.baselines import BASELINES, NET_OF, BaselineConfig, load_baselines
    from .ood.baselines.checkpoint import file_name
    from .ood.model_folder import ModelFolderError, check_folder
    from .policy.config import PolicyConfig
    from .threads import hold_threads
    from .training.baselines import BaselineTraining, demonstration_frames, save_baseline, train_baseline

    names = list(BASELINES) if kinds.strip() == "all" else [k.strip() for k in kinds.split(",") if k.strip()]
    for name in names:
        _one_of("KINDS", name, BASELINES)
    if not names:
        _bad_input("KINDS: give at least one baseline")
    _dataset(data)
    check_output_folder(out_dir, "--out", (data,))
    if calibration is not None:
        _dataset(calibration, "--calibration")
    if calibration is not None:
        try:
            check_folder(out_dir)
        except ModelFolderError as e:
            _bad_input(f"--out: {e}; calibrate the folder first (`infer-bt calibrate --model {out_dir} --data ...`)")
    hold_threads(threads)
    policy_model = None  # the folder's policy: its image size and action scales (RND's actions are normalised by them)
    if os.path.isfile(out_dir / "policy.pt"):
        from .policy.train import load_checkpoint

        policy_model = load_checkpoint(out_dir / "policy.pt")[0]
    pcfg = policy_model.cfg if policy_model is not None else PolicyConfig()
    scale = (pcfg.v_scale, pcfg.omega_scale)
    nets = list(dict.fromkeys(NET_OF[n] for n in names))
    tcfg = BaselineTraining(epochs=epochs, seed=seed, every=every, threads=threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                  console=console, disable=not console.is_terminal) as bar:
        frames = demonstration_frames(data, every, scale, tcfg.val_fraction)
        for net_name in nets:
            task = bar.add_task(f"train {net_name}", total=epochs, info="")
            net, metrics = train_baseline(frames, BaselineConfig(net_name, image=tuple(pcfg.image)), tcfg,
                                          on_epoch=lambda m, task=task: bar.update(
                                              task, completed=m["epoch"], info=f"val loss {m['val_loss']:.5f}"))
            save_baseline(out_dir / file_name(net_name), net, metrics, data, tcfg)
            out.print(f"wrote {out_dir / file_name(net_name)} ({metrics['frames']} frames; validation loss "
                      f"{metrics['val_loss'][0]:.5f} → {metrics['val_loss'][-1]:.5f})")
    if calibration is None:
        out.print(f"calibrate them: infer-bt train-baseline ... --calibration DATA, or infer-bt calibrate --model {out_dir}")
        return
    from .training.calibrate import add_to_folder, calibrate_baselines

    cal = json.loads((out_dir / "band.json").read_text())
    cfg = CalibrationConfig.from_dict(cal.get("calibration") or {})
    assert policy_model is not None  # check_folder found policy.pt
    with Progress(TextColumn("calibrate {task.fields[stage]}"), BarColumn(), MofNCompleteColumn(), console=console,
                  disable=not console.is_terminal) as bar:
        task = bar.add_task("calibrate", total=None, stage="")
        done, report = calibrate_baselines(policy_model, calibration, load_baselines(out_dir, names), cfg,
                                           on_progress=lambda st, i, n: bar.update(task, total=n, completed=i, stage=st))
    written = add_to_folder(out_dir, done, report)
    for name in done:
        out.print(f"  {name:8s} {report[name + '_chosen']} band; held-out false-alarm rate "
                  f"{report[name + '_' + report[name + '_chosen'] + '_false_alarm_rate']:.3f}")
    out.print(f"added {', '.join(done)} to {written}")


_CAL = CalibrationConfig()  # the calibrate command's defaults: the shipped recipe's


@app.command()
def calibrate(
    model: Path = typer.Option(..., help="folder with policy.pt (from `infer-bt train`)"),
    data: Path = typer.Option(..., help="nominal calibration dataset (collect --split calibration)"),
    detector: str = typer.Option(_CAL.detector, "--detector", "--score", help="the folder's default detector: proximity (patch "
                                 "+ the proximity net's nearness; needs proximity.pt in --model), patch (per-cell "
                                 "Gaussians of the encoder features), mahalanobis (of mu) or vib_kl (the paper's KL); "
                                 "every one is fitted and can drive a run (run --detector); auto: proximity when "
                                 "proximity.pt is there, else patch"),
    alpha: float = typer.Option(_CAL.alpha, min=0.001, max=0.5, help="significance level"),
    chunk: int = typer.Option(_CAL.T, "--chunk", min=5, help="T: calibration window length in steps"),
    onset_alpha: float = typer.Option(_CAL.onset_alpha, min=0.0, max=0.5, help="significance level of the onset channel (the score "
                                      "over the median of its last --onset-history ticks; catches sudden onsets under "
                                      "the band); the detector's nominal false-alarm rate is at most alpha + this; 0: off"),
    onset_history: int = typer.Option(_CAL.onset_history, min=1, help="ticks the onset channel's recent level is the median of"),
    onset_source: str = typer.Option(_CAL.onset_source, help="what the onset ratio is taken of: score (the detector's "
                                      "own) or patch (its appearance part, for the proximity detector)"),
    change_alpha: float = typer.Option(_CAL.change_alpha, min=0.0, max=0.5, help="significance level of the change "
                                       "channel (what the previous frame, shifted by the robot's motion, cannot "
                                       "explain: something that appeared within a tick); 0: off"),
    change_data: Optional[Path] = typer.Option(None, help="fit the change channel's band on this dataset instead: the "
                                               "policy's own nominal rollouts (`collect --driver policy --model "
                                               "MODEL`), whose frames change as the deployed robot's do (shipped)"),
    change_hold: int = typer.Option(_CAL.change_hold, min=1, help="ticks the change channel stays OOD after its score "
                                    "passed the bound (at least the missions' detection.n_consecutive)"),
    debounce: int = typer.Option(_CAL.debounce, min=1, max=50, help="fit the bands for a detector that waits for this many "
                                 "consecutive ticks outside a bound (run missions with detection.n_consecutive at "
                                 "least this; the shipped trees wait 3); 1: every tick outside is an alarm (the "
                                 "paper's band)"),
    patch_dims: int = typer.Option(0, min=0, help="feature channels the patch score's per-cell Gaussians keep, drawn "
                                                  "at random with --seed (PaDiM's reduction: fewer is faster; 40 of the "
                                                  "default encoder's 80 lost close-pedestrian detections); 0: all (shipped)"),
    vib_kl_sides: int = typer.Option(_CAL.vib_kl_sides, min=1, max=2, help="2: a two-sided band for the paper's KL (it falls for a "
                                     "black frame); 1: the paper's upper band"),
    vib_kl_smoothing: float = typer.Option(_CAL.vib_kl_smoothing or 0.0, min=0.0,
                                           help="a Kalman smoother on the paper's KL, as the ratio of its process to "
                                           "measurement variance (smaller: smoother); 0: none"),
    vib_kl_bins: str = typer.Option(_CAL.vib_kl_bins, help="the paper's KL heatmap bins: share (each bin's share of the "
                                    "Grad-CAM mass) or otsu (Otsu-binarised Grad-CAM, as the authors' code)"),
    seed: int = typer.Option(_CAL.seed, min=0, max=2**32 - 1, help="fixes the C_mu / C_w and held-out splits (and the patch channels)"),
) -> None:
    """Fit every detector the model supports (the paper's baselines too, when `train-baseline` put them in the
    folder), each with its functional conformal band (plain and modulated; the plain one unless the modulated is
    better on held-out episodes), onset channel and heatmap bins; writes band.json (and patch.npz) beside policy.pt.
    The defaults are the shipped model's recipe."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from .ood.baselines import load_baselines
    from .ood.detectors import calibratable, canonical, legacy
    from .ood.proximity import load_proximity
    from .policy.train import load_checkpoint
    from .training.calibrate import calibrate as do_calibrate

    has_proximity = os.path.isfile(model / "proximity.pt")
    detector = canonical(detector)
    _one_of("--detector", detector, ("auto", *calibratable()))
    _one_of("--onset-source", onset_source, ("score", "patch"))
    _one_of("--vib-kl-bins", vib_kl_bins, ("share", "otsu"))
    if not os.path.isfile(model / "policy.pt"):
        _bad_input(f"{model}: no policy.pt; train one with `infer-bt train`")
    if detector == "proximity" and not has_proximity:
        _bad_input(f"{model}: --detector proximity needs proximity.pt there (`infer-bt train-proximity --out {model}`)")
    _dataset(data)
    if change_data is not None:
        _dataset(change_data, "--change-data")
    try:
        cfg = CalibrationConfig(detector=detector, alpha=alpha, T=chunk, onset_alpha=onset_alpha,
                                onset_history=onset_history, onset_source=onset_source, change_alpha=change_alpha,
                                change_hold=change_hold, debounce=debounce, seed=seed, patch_dims=patch_dims or None,
                                vib_kl_sides=vib_kl_sides, vib_kl_smoothing=vib_kl_smoothing or None,
                                vib_kl_bins=vib_kl_bins)
    except ValueError as e:
        _bad_input(f"calibrate: {e}")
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
            _bad_input(f"{data}: {e}")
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


@app.command("guard-report")
def guard_report_cmd(
    model: str = typer.Option("default", help="`default` (shipped) or a model folder (with ranges.pt or proximity.pt)"),
    episodes: int = typer.Option(30, min=1, help="held-out worlds to render frames in (about 73 frames each)"),
    seed: int = typer.Option(7, min=0, max=2**32 - 1, help="the frames' seed (the shipped free-space net was trained on seed 0)"),
    clearance: float = typer.Option(PARAMETERS["guard_clearance_m"].default, min=0.1,
                                    max=PARAMETERS["guard_clearance_m"].le,
                                    help="the guard's clearance (m) to score it at (guard_clearance_m)"),
    json_flag: bool = typer.Option(False, "--json", help="print the report as one JSON object"),
) -> None:
    """How well the folder's camera-based free-space estimate serves the tree's guard, frame by frame, against the
    renderer's depth: how often it would stop a straight drive with the way clear (false blocks), and how often it
    would miss something nearer than the clearance in the way (misses, in that one frame)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from .evaluation.guard_report import guard_report

    policy = _load_policy(model, None)
    with Progress(TextColumn("guard-report: render"), BarColumn(), MofNCompleteColumn(), console=console,
                  transient=True) as bar:
        task = bar.add_task("render", total=episodes)
        report = guard_report(policy.folder, policy.model.cfg.rig().column_angles(), episodes, seed, clearance,
                              on_progress=lambda i, n: bar.update(task, completed=i))
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"guard report · {model} · clearance {clearance:g} m · {report['frames']} frames (seed {seed})")
    for c in ("net", f"false blocks (of {report['clear_frames']})", f"misses (of {report['near_frames']})"):
        t.add_column(c)
    for name, r in report["nets"].items():
        fb, miss = r["false_block_rate"], r["miss_rate"]
        t.add_row(name, "-" if fb is None else f"{fb:.3f}", "-" if miss is None else f"{miss:.3f}")
    out.print(t)


@app.command("ood-report")
def ood_report(
    model: str = typer.Option("default", help="`default` (shipped) or a folder with policy.pt and band.json"),
    out_dir: Path = typer.Option(..., "--out", help="folder for report.json, roc.png, heatmaps.png"),
    seeds: int = typer.Option(6, min=1, help="held-out worlds per segment kind and style group"),
    json_flag: bool = typer.Option(False, "--json", help="print the report as one JSON object"),
    detector: Optional[str] = typer.Option(None, help="the calibrated detector to report (proximity, vib_kl, patch, "
                                           "mahalanobis); default: the model's"),
    split: str = typer.Option("dev", help="world seeds: dev (from 0, to tune on) or test (from 100000, to report)"),
) -> None:
    """Per-frame AUROC per failure type (familiar and novel styles) of a detector's score, beside every other
    calibrated detector's; band false alarms; side-bin accuracy."""
    from rich.progress import Progress, TextColumn, TimeElapsedColumn

    from .evaluation.ood_report import build_report, write_plots
    from .evaluation.scenarios import SPLIT_FIRST_SEED

    _one_of("--split", split, tuple(SPLIT_FIRST_SEED))
    check_output_folder(out_dir, "--out")
    for name in ("report.json", "roc.png", "heatmaps.png"):
        check_output(out_dir / name, "--out")
    policy = _load_policy(model, detector)
    with Progress(TextColumn("ood-report: {task.completed} frames"), TimeElapsedColumn(), console=console) as bar:
        task = bar.add_task("frames", total=None)
        report, raw = build_report(policy, seeds, on_progress=lambda n: bar.update(task, completed=n),
                                   first_seed=SPLIT_FIRST_SEED[split])
        report["split"] = split
    write_atomic(out_dir / "report.json", json.dumps(report, indent=2))
    plots = write_plots(out_dir, raw, report)
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"OOD report · {report['model']} · score {report['score']} · alpha {report['alpha']}")
    t.add_column("type")
    # a two-sided band flags both ways: its AUROC ranks frames by how far outside the band they are
    t.add_column("AUROC" if policy.band.sides == 1 else "AUROC (two-sided)", justify="right")
    t.add_column("familiar", justify="right")
    t.add_column("novel", justify="right")
    others = [n for n in report.get("auroc_by_score", {}) if n != report["score"]]
    if not others and "auroc_kl" in report:
        others, report = ["vib_kl"], {**report, "auroc_by_score": {"vib_kl": report["auroc_kl"]}}
    for n in others:
        t.add_column("vib_kl (paper)" if n == "vib_kl" else n, justify="right")
    for k, v in report["auroc"].items():
        g = report["auroc_by_group"]
        row = [k, f"{v:.3f}", f"{g['familiar'].get(k, float('nan')):.3f}", f"{g['novel'].get(k, float('nan')):.3f}"]
        row += [f"{report['auroc_by_score'][n][k]:.3f}" for n in others]
        t.add_row(*row)
    out.print(t)
    onset = (f" (band alone {report['false_alarm_rate_band']:.3f}, with the onset channel at alpha {report['onset']['alpha']})"
             if report.get("onset") else "")
    out.print(f"detector false-alarm rate {report['false_alarm_rate']:.3f}{onset} over {report['n']['nominal_windows']} windows; "
              f"side-bin accuracy {report['bin_accuracy']:.3f} (strict side {report['side_accuracy']:.3f}) "
              f"on {report['detected_side_frames']} detected side-pedestrian frames; heaviest bin on the pedestrian's "
              f"side on every such frame {report['bin_accuracy_all']:.3f}")
    out.print("wrote " + ", ".join(str(p) for p in [out_dir / "report.json", *plots]))


@app.command("benchmark-ood")
def benchmark_ood(
    model: str = typer.Option("default", help="`default` (shipped) or a folder with policy.pt and band.json"),
    out_dir: Path = typer.Option(..., "--out", help="folder for benchmark.json and fig3.png"),
    detector: Optional[str] = typer.Option(None, help="comma-separated calibrated detectors to compare (default: "
                                           "every one the model's band.json has)"),
    n: int = typer.Option(180, min=2, help="trajectories (even): half with one failure at 8 s, half normal; the "
                          "paper's test set has 180"),
    json_flag: bool = typer.Option(False, "--json", help="print the report as one JSON object"),
    workers: int = typer.Option(1, min=1, help="local worker processes (each loads the detectors once); the results "
                                "are the same for any number"),
    ray: Optional[str] = typer.Option(None, help="run on Ray instead: auto, local, or a cluster address (needs the "
                                      "ray extra)"),
    threads: int = typer.Option(1, min=1, help="torch and BLAS threads per worker (the benchmarks' setting is 1)"),
) -> None:
    """The paper's detection / recognition benchmark (its Fig. 3): N ten-second trajectories of held-out worlds,
    every detector on the same frames; detection ROC across the band's alpha, per-bin recognition ROCs at a TPR of
    0.9, on each detector's score and band alone (the paper's protocol) and with its alarm's onset and change
    channels too (as a run flags). Writes benchmark.json and a four-panel figure."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from .evaluation.paper_benchmark import benchmark, write_figure
    from .ood.model_folder import calibrated_names, policy_folder

    if n % 2:
        _bad_input(f"--n: {n} is odd; the test set is half failures, half normal")
    _outputs((), out=out_dir / "benchmark.json")  # checked before minutes of work, not after
    _outputs((), out=out_dir / "fig3.png")
    first = _load_policy(model)
    folder = policy_folder(model)
    names = ([d.strip() for d in detector.split(",") if d.strip()] if detector
             else calibrated_names(json.loads((folder / "band.json").read_text())))
    if not names:
        _bad_input("--detector: give at least one detector")
    policies = {}
    for name in names:
        p = first if name == first.detector_name else _load_policy(model, name)
        if p.alarm.band.deviations is None:
            _bad_input(f"{folder}: the {name} band was saved without its calibration deviations, which tracing alpha "
                       f"needs; recalibrate (`infer-bt calibrate --model {folder} --data ...`)")
        policies[p.detector_name] = p
    with Progress(TextColumn("benchmark-ood"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console, transient=True) as bar:
        task = bar.add_task("trajectories", total=n)
        try:
            report = benchmark(policies, n, on_progress=lambda i, total: bar.update(task, completed=i), model=model,
                               workers=workers, ray=ray, threads=threads)
        except ValueError as e:  # --ray without Ray, or no cluster at the address
            _bad_input(str(e))
    report["model"] = str(model)
    write_atomic(out_dir / "benchmark.json", json.dumps(report, indent=1))
    write_figure(report, out_dir / "fig3.png")
    if json_flag:
        print(json.dumps(report))
        return
    t = Table(title=f"the paper's OOD benchmark · {n} trajectories · {report['model']}")
    for c in ("detector", "detection AUC", "TPR / FPR at its alpha", "alpha at TPR 0.9", "left", "middle", "right",
              "step (ms)"):
        t.add_column(c, justify="left" if c == "detector" else "right")
    rows = [(name, d) for name, d in report["detectors"].items()]
    rows += [(f"{name}, whole alarm", d) for name, d in report["alarms"].items()]
    for name, d in rows:
        rec = [("-" if d["recognition_auc"][b] is None else f"{d['recognition_auc'][b]:.2f}")
               for b in ("left", "middle", "right")]
        t.add_row(name, f"{d['detection_auc']:.2f}", f"{d['tpr_at_shipped_alpha']:.2f} / {d['fpr_at_shipped_alpha']:.2f}",
                  f"{d['alpha_at_tpr_0.9']:g}", *rec, f"{d['step_ms']:.1f}")
    out.print(t)
    out.print(f"wrote {out_dir / 'benchmark.json'}, {out_dir / 'fig3.png'}")


def _load_policy(model: str, detector: str | None = None):
    """The policy a command's --model names (with its calibrated ``detector``), with the measured thread settings
    held (`hold_threads`)."""
    from .ood.model_folder import ModelFolderError, check_folder, missing_files, policy_folder
    from .ood.policy import OODAwarePolicy
    from .threads import hold_threads

    hold_threads()

    folder = policy_folder(model)
    for f in missing_files(folder)[:1]:
        _bad_input(f"{folder}: no {f} (train with `infer-bt train`, then `infer-bt calibrate`)")
    try:
        check_folder(folder, detector)
    except ModelFolderError as e:
        _bad_input(f"--detector: {e}" if detector else str(e))
    return OODAwarePolicy.load(model, detector)


@app.command("closed-loop")
def closed_loop_cmd(
    model: str = typer.Option("default", "--model", "--policy", help="a shipped model (default, gnm) or a model folder; "
                              "a goal-conditioned one follows the route's goal views"),
    seeds: int = typer.Option(10, min=1, help="held-out worlds per segment kind"),
    length_m: float = typer.Option(100.0, "--length-m", help="route length to drive"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="write every run as JSON"),
) -> None:
    """The policy alone (no tree) follows the path through each segment kind: reached / collided per seed."""
    from .evaluation.closed_loop import closed_loop

    if not 1.0 <= length_m <= 5000.0:
        _bad_input(f"--length-m: {length_m:g} is not between 1 and 5000 m")
    json_out = _outputs((), json=json_out)["json"]
    policy = _load_policy(model)

    def show(r: dict) -> None:
        goals = f" goals passed {r['goals_passed']}/{r['goals']}" if "goals" in r else ""
        console.print(f"{r['kind']:9s} seed {r['seed']}: {'reached' if r['reached'] else 'FAILED'} "
                      f"s={r['s_m']} m t={r['t_s']} s collision={r['collision']} |lat|={r['mean_abs_lateral_m']}{goals}")

    result = closed_loop(policy, seeds, length_m, on_run=show)
    if json_out:
        _write_or_report(json_out, json.dumps(result, indent=2))
    out.print(f"reached {length_m:g} m without collision: " + ", ".join(f"{k} {v}/{seeds}" for k, v in result["reached"].items()))


@app.command("build-default")
def build_default_cmd(
    work: Optional[Path] = typer.Option(None, help="working folder for the datasets and the model (resumable; "
                                        "default: data/MODEL)"),
    out_dir: Optional[Path] = typer.Option(None, "--out", help="where to put policy.pt and band.json (default: package data)"),
    model: str = typer.Option("default", help="which shipped model: default (the dec path follower, with every "
                              "detector) or gnm (the goal-conditioned policy)"),
) -> None:
    """Rebuild a shipped model from seeded data: collect → train → calibrate (default: about 20 minutes on 2 cores;
    gnm: about 25)."""
    from .build_default import build_default, build_gnm
    from .ood.model_folder import ASSETS

    _one_of("--model", model, ("default", "gnm"))
    build = build_default if model == "default" else build_gnm
    build(work or Path("data") / model, out_dir or ASSETS / model, log=lambda s: console.print(s, highlight=False))


def _is_tree_file(p: Path) -> bool:
    """A tree file (XML, or YAML with a root) rather than a mission; read errors surface as `SpecError`."""
    from .specfile import read_yaml

    if p.suffix == ".xml":
        return True
    data = read_yaml(p)[0]
    return isinstance(data, dict) and ("root" in data or not {"world", "legs"} & data.keys())


def _check_builds(src) -> None:
    """Build a checked tree with no robot or policy attached: whatever `run` would refuse to build, validate refuses."""
    import py_trees

    from .bt.loader import build_tree
    from .bt.services import Services

    py_trees.blackboard.Blackboard.clear()
    try:
        build_tree(src, Services(None, None))  # type: ignore[arg-type]
    finally:
        py_trees.blackboard.Blackboard.clear()


@app.command()
def validate(paths: list[str] = typer.Argument(..., help="mission or tree files (YAML; trees also BT.CPP XML), or the "
                                              "names of built-in missions and trees")) -> None:
    """Check mission and tree files; one line per bad file (file:line: field: message), exit 2 if any is bad.

    A mission is checked with the tree it names (its detection/recovery values override the tree's parameters, and
    each must be one the tree declares), and against the policy it names (the model files are there and whole; its
    band.json is finite and fits the mission's alpha, chunk and debounce). Trees are built, and a node that must run
    every tick under a composite with memory gets a warning.
    """
    from .bt.loader import check_tree
    from .bt.tree_source import read_tree
    from .mission.runner import check_policy, check_route, mission_tree
    from .mission.schema import load_mission
    from .shipped import MISSION_SUFFIXES, TREE_SUFFIXES, resolve

    bad = broken = 0
    for name in paths:
        p = resolve(name, "mission", MISSION_SUFFIXES) or resolve(name, "tree", TREE_SUFFIXES) or Path(name)
        try:
            if _is_tree_file(p):
                src = check_tree(read_tree(p))
                _check_builds(src)
                what = f"tree {src.name}, {sum(1 for _ in src.bt_index[src.main_id].iter()) - 1} nodes"
            else:
                m = load_mission(p)
                src, _ = mission_tree(m)
                _check_builds(src)
                check_policy(m, src)
                check_route(m)
                what = f"tree {src.name}, policy {m.policy}"
            for line in src.warnings:
                say(line, "yellow")
            show(f"{p}: ok ({what})")
        except SpecError as e:
            say(str(e))
            bad += 1
        except Exception as e:  # noqa: BLE001 - one file's internal error must not change the others' verdicts
            first = (str(e).splitlines() or [""])[0]
            say(f"{p}: {type(e).__name__}: {first}", "red", "internal error: ")
            broken += 1
    if broken:
        raise typer.Exit(1)
    if bad:
        raise typer.Exit(2)


@app.command()
def params(
    mission_path: str = typer.Argument(..., metavar="MISSION", help="a mission path or a built-in mission"),
    tree: Optional[str] = typer.Option(None, help="another tree than the mission's (a name or a path)"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object: name -> {value, source, file, line}"),
) -> None:
    """The tree parameters a mission runs with, and where each value comes from: the tree's defaults, or the
    mission's detection / recovery sections."""
    from .mission.runner import mission_tree

    mission = _mission(mission_path)
    src, dropped = mission_tree(mission, tree)
    rows = {k: {"value": v.value, "source": v.source, "file": v.path, "line": v.line, "field": v.field}
            for k, v in src.effective.items()}
    if json_flag:
        print(json.dumps({"mission": mission.name, "tree": src.name, "tree_file": str(src.path), "parameters": rows,
                          "not_declared": dropped}))
        return
    t = Table(title=f"{mission.name} · tree {src.name} ({src.path})")
    for c in ("parameter", "value", "from", "where"):
        t.add_column(c)
    for k, r in rows.items():
        t.add_row(k, str(r["value"]), r["source"], f"{r['file']}:{r['line']}", style="bold" if r["source"] == "mission" else None)
    out.print(t)
    if dropped:
        say(f"the mission sets {', '.join(dropped)}, which tree {src.name!r} does not declare", "yellow", "note: ")


@app.command()
def plot(
    summary: Path = typer.Argument(..., metavar="RUN", help="a run summary (infer-bt run --json) or a recording (.rrd)"),
    out_png: Path = typer.Option(..., "--out", help="PNG to write"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Draw a run: the route map with the trajectory, detections and recoveries, the score against the band, and the
    events — from the run summary or from its Rerun recording."""
    from .specfile import read_json
    from .viz.plot import MAX_SUMMARY_BYTES, RunPicture, plot_run

    out_png = _outputs((summary,), force, out=out_png)["out"]
    if not os.path.isfile(summary):
        _bad_input(f"{summary}: no such file")
    try:
        if summary.suffix == ".rrd":
            pic = RunPicture.from_recording(summary)
        else:
            data = read_json(summary, MAX_SUMMARY_BYTES)
            if not isinstance(data, dict):
                raise ValueError("a run summary is a JSON object")
            pic = RunPicture.from_summary(data)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - a damaged file can fail anywhere in its reader (rerun raises a Rust panic)
        first = (str(e).splitlines() or [""])[0][:200]
        _bad_input(f"{summary}: not a readable run summary or recording ({type(e).__name__}: {first})")
    plot_run(pic, out_png)
    out.print(Text(f"wrote {out_png}"))


@app.command()
def nodes(markdown: bool = typer.Option(False, "--markdown", help="print the Markdown reference (docs/nodes.md)"),
          groot: bool = typer.Option(False, "--groot", help="print a Groot2 palette (TreeNodesModel XML) of the "
                                     "project's nodes: load it in Groot2 to draw trees with them")) -> None:
    """List the node palette: every node type a tree may use, its parameters, ports and statuses."""
    from .bt.palette import PALETTE, palette_markdown

    if markdown:
        print(palette_markdown(), end="")
        return
    if groot:
        from .bt.groot_palette import groot_palette

        print(groot_palette(), end="")
        return
    t = Table(title="node palette (infer-bt nodes --markdown for the full reference)")
    for c in ("type", "kind", "parameters", "ports"):
        t.add_column(c)
    for n in PALETTE.values():
        t.add_row(n.tag, n.kind, ", ".join(k + (" (required)" if p.required else f"={p.default!r}") for k, p in n.params.items()),
                  ", ".join(f"{k}({p.direction})" for k, p in n.ports.items()))
    out.print(t)


@app.command("detectors")
def detectors_cmd(json_flag: bool = typer.Option(False, "--json", help="print one JSON object: name -> what it declares")
                  ) -> None:
    """List the registered detector kinds (this package's, and those added by an ``infer_bt.detectors`` entry point):
    what each is, how its band is fitted, and whether it serves goal-conditioned policies."""
    from .ood.detectors import registry

    kinds = {k: {"help": c.help, "aliases": list(c.aliases), "sides": 2 if c.two_sided else 1,
                 "goal_policies": c.goal_policies, "change_channel": c.change_channel,
                 "fitted_by": "train-baseline, then calibrate" if c.trained else "calibrate", "module": c.__module__}
             for k, c in registry().items()}
    if json_flag:
        print(json.dumps(kinds, indent=2))
        return
    t = Table(title="detector kinds (`--detector NAME` in calibrate, run, eval, ood-report, benchmark-ood)")
    for c in ("name", "what it is", "band", "goal policies", "fitted by"):
        t.add_column(c)
    for k, d in kinds.items():
        t.add_row(k + (f" ({', '.join(d['aliases'])})" if d["aliases"] else ""), d["help"],
                  f"{d['sides']}-sided" + ("" if d["change_channel"] else ", no change channel"),
                  "yes" if d["goal_policies"] else "no", d["fitted_by"])
    out.print(t)


@app.command()
def schema() -> None:
    """Print the mission file JSON Schema (for editor autocompletion)."""
    from .mission.schema import MissionSpec

    print(json.dumps(MissionSpec.model_json_schema(), indent=2))


@bench_app.command("sim")
def bench_sim(
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    frames: int = typer.Option(400, help="frames per resolution"),
) -> None:
    """Three-camera render rate at 64x48 and 96x72 on one thread, and collection throughput."""
    from .bench import bench_sim as run_bench

    _print_figures("bench sim", run_bench(frames), json_flag)


@bench_app.command("policy")
def bench_policy(
    model: str = typer.Option("default", help="`default` or a model folder"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    reps: int = typer.Option(200, help="timed repetitions"),
) -> None:
    """Per-step latency on one thread: plain forward vs the full step (forward + KL + score + heatmap + band + bins;
    step_ms with the calibrated score, step_<score>_ms with each other one) vs pytorch-grad-cam."""
    from .bench import bench_policy as run_bench

    _load_policy(model)
    _print_figures("bench policy", run_bench(model, reps), json_flag)


@bench_app.command("tree")
def bench_tree(
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    ticks: int = typer.Option(3000, help="timed ticks for the overhead figure"),
) -> None:
    """Tree tick overhead (perception excluded) and campus_300m's real-time factor with the informed tree."""
    from .bench import bench_tree as run_bench

    _print_figures("bench tree", run_bench(ticks), json_flag)


@bench_app.command("run")
def bench_run(
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
    mission: str = typer.Option("campus_300m", help="the mission to time (a built-in name or a path)"),
) -> None:
    """Real-time factor of a whole run without observers, with a Rerun recording, and with the live view; and the
    `infer-bt run` process's run time with one other core kept busy against a quiet one (busy_over_quiet)."""
    from .bench import bench_run as run_bench

    _print_figures("bench run", run_bench(str(mission)), json_flag)


@bench_app.command("soak")
def bench_soak(
    runs: int = typer.Option(10, min=1, help="runs of the mission in one process"),
    seed: int = typer.Option(0, min=0, max=2**32 - 1, help="draws every run's world seed and failure placements"),
    mission: str = typer.Option("campus_300m", help="the mission (a built-in name or a path)"),
    json_flag: bool = typer.Option(False, "--json", help="print one JSON object"),
) -> None:
    """Run a mission again and again with new seeds and moved failures, recording to Rerun: crashes, outcomes, and
    resident memory at the start and end of every run (a leak shows as growth from the first run's end to the
    last's)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from .bench import bench_soak as run_bench

    with Progress(TextColumn("soak"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task("soak", total=runs, last="")
        figures = run_bench(runs, seed, mission, on_run=lambda r: bar.update(
            task, advance=1, last=f"{r['outcome']} · RSS {r['rss_end_mb']:.0f} MB"))
    if json_flag:
        print(json.dumps(figures))
        return
    t = Table(title=f"bench soak · {runs} runs of {mission}")
    for c in ("run", "seed", "outcome", "distance (m)", "RSS start (MB)", "RSS end (MB)"):
        t.add_column(c)
    for r in figures["per_run"]:
        t.add_row(str(r["run"]), str(r["seed"]), r["outcome"], str(r.get("distance_m", "-")), f"{r['rss_start_mb']:.1f}",
                  f"{r['rss_end_mb']:.1f}")
    out.print(t)
    out.print(f"crashes {figures['crashes']}; outcomes {figures['outcomes']}; RSS growth to the last run's end from the "
              f"first's {figures['rss_growth_from_first_run_end']:+.1%}, from the second's "
              f"{figures['rss_growth_from_second_run_end']:+.1%}")


def _print_figures(title: str, figures: dict, json_flag: bool) -> None:
    if json_flag:
        print(json.dumps(figures))
        return
    t = Table(title=title)
    t.add_column("figure")
    t.add_column("value", justify="right")
    for k, v in figures.items():
        t.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    out.print(t)


def _stopped(e: KeyboardInterrupt) -> None:
    """Ctrl-C outside work that stops cleanly, with no handler of `infer_bt.signals` (the CLI called from Python): one
    line, the temporaries removed, exit 130."""
    discard_temporaries()
    say(f"{e or 'interrupted (SIGINT)'}: stopped; unfinished outputs were removed", "red")
    sys.exit(130)


def main() -> None:
    """The command line: exit 0 done, 2 bad input (one line), 1 internal error (one line), 130 interrupted (the
    console script's own handlers, `infer_bt.signals`, end a command that a signal stops before its work can stop
    cleanly: exit 130 or 143)."""
    try:
        rc = app(standalone_mode=False)  # returns an Exit's code instead of raising it in this mode
        sys.exit(rc if isinstance(rc, int) else 0)
    except (SpecError, DatasetError) as e:
        say(str(e))
        sys.exit(2)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        sys.exit(130)
    except TyperException as e:  # usage errors: an unknown option, a missing argument, a bad value
        ctx = getattr(e, "ctx", None)
        command = ctx.command_path if ctx is not None else "infer-bt"
        say(f"{command}: {e.format_message()} (see {command} --help)", "red", "usage error: ")
        sys.exit(getattr(e, "exit_code", 2) or 2)
    except SystemExit:
        raise
    except KeyboardInterrupt as e:
        _stopped(e)
    except Exception as e:  # noqa: BLE001 - the contract: internal errors are exit 1 with one line
        first = (str(e).splitlines() or [""])[0]
        say(f"{type(e).__name__}: {first}", "red", "internal error: ")
        sys.exit(1)


if __name__ == "__main__":
    main()
