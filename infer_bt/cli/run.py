"""Running missions: ``run`` one (with its summary, trace, map and Rerun recording) and ``plot`` its summary."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table
from rich.text import Text

from ..signals import graceful
from ..specfile import printable
from .app import app, bad_input, out, say, show
from .inputs import (
    FORCE_HELP,
    check_outputs,
    mission_arg,
    mission_inputs,
    one_of,
    with_detector,
)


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
                                           "(`infer-bt detectors` lists the kinds); default: the mission's, else the "
                                           "model's"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    bag: Optional[Path] = typer.Option(None, "--bag", help="record the run as a ROS 2 bag folder (MCAP): cameras, "
                                       "odometry, commands, the tree's status, the help request (the ros2 extra)"),
    robot: Optional[str] = typer.Option(None, help="who is driven (default: the mission's robot:): sim (the built-in "
                                        "simulator, as fast as it runs) or ros2 (a ROS 2 robot over DDS, in real "
                                        "time: three camera topics and /odom in, /cmd_vel out; `infer-bt sim-serve` "
                                        "serves the simulator as one; the ros2 extra)"),
    domain_id: Optional[int] = typer.Option(None, "--domain-id", min=0, max=232,
                                            help="with --robot ros2: the ROS_DOMAIN_ID (default: the environment's, else 0)"),
    realtime: bool = typer.Option(True, "--realtime/--no-realtime", help="with --robot ros2: hold 10 Hz of wall time "
                                  "(--no-realtime: as fast as the robot answers, waiting for each answer, for a "
                                  "lockstep sim-serve; a sensor is then stale only after 30 s)"),
    stale_s: Optional[float] = typer.Option(None, "--stale-s", min=0.05, max=10.0, help="with --robot ros2: a camera "
                                            "or /odom silent this long stops the robot and asks for help, naming it "
                                            "(default: the mission's ros2.stale_s, 0.3)"),
) -> None:
    """Run a mission: tick the behaviour tree at 10 Hz (in the built-in simulator as fast as the machine allows, on a
    ROS 2 robot in real time) and summarise the run.

    The summary (--json) is written atomically also when the run ends in help_requested, collision, timeout, an
    internal error, or Ctrl-C (aborted; the robot is stopped first). Exit 0 for any finished run, 2 for bad input,
    1 for an internal error.
    """
    one_of("--driver", driver, ("tree", "expert"))
    if robot is not None:
        one_of("--robot", robot, ("sim", "ros2"))
    if seed is not None and not 0 <= seed < 2**32:
        bad_input(f"--seed: {seed} is not between 0 and 2^32 - 1")
    mission = mission_arg(mission_path)
    if without_failures:
        mission = mission.model_copy(update={"failures": []})
    if detector is not None:
        mission = with_detector(mission, detector)
    paths = check_outputs(mission_inputs(mission, tree), force, json=json_out, trace=trace, preview=preview_png,
                     rerun=rerun_file)
    json_out, trace, preview_png, rerun_file = (paths[k] for k in ("json", "trace", "preview", "rerun"))
    from ..run_outputs import RunOutputs, run_with_outputs
    from ..threads import hold_threads

    hold_threads(threads)
    kinds = {"warning": ("yellow", ""), "note": ("yellow", "note: ")}
    robot = robot or mission.robot
    if robot == "ros2" and driver == "expert":
        bad_input("--driver expert: the privileged driver runs in the simulator only (--robot sim)")
    the_robot = None
    spec = mission.ros2
    if robot == "ros2":
        try:
            from ..ros2.dds import Node
            from ..ros2.robot import Ros2Topics, ros2_robot
        except ImportError:
            bad_input("--robot ros2: needs the ros2 extra (pip install 'infer-bt[ros2]')")
        # --no-realtime waits for each answer (a lockstep sim-serve steps when it can), so a slow one is not silent
        the_robot = ros2_robot(Ros2Topics.of(spec), image_size=spec.image_size, fresh_wait_s=0.1 if realtime else 30.0,
                               node=Node(domain_id if domain_id is not None else spec.domain_id))
    if bag is not None:
        if os.path.lexists(bag):
            bad_input(f"--bag: {bag} exists; a bag is a new folder")
        if not os.path.isdir(bag.parent or "."):
            bad_input(f"--bag: {bag.parent} is not a folder")
        try:
            import rosbags  # noqa: F401
        except ImportError:
            bad_input("--bag: needs the ros2 extra (pip install 'infer-bt[ros2]')")
    result = run_with_outputs(mission, tree, seed, RunOutputs(json_out, trace, preview_png, rerun_file, rerun_serve,
                                                              rerun_connect, out if live else None, bag),
                              driver, note=lambda line, kind: out.print(line) if kind == "url" else say(line, *kinds[kind]),
                              robot=the_robot, realtime=realtime if the_robot is not None else None,
                              stale_s=stale_s if stale_s is not None else spec.stale_s if realtime else 30.0)
    summary, failed = result.summary, result.failed
    if not quiet:
        print_summary(summary)
        if rerun_file and rerun_file not in dict(failed):
            show(f"recording: {rerun_file} — open it with `rerun {rerun_file}`")
        if json_out and json_out not in dict(failed):
            show(f"summary: {json_out} — draw it with `infer-bt plot {json_out} --out run.png`")
    if failed:
        also = f" (also not written: {', '.join(str(p) for p, _ in failed[1:])})" if len(failed) > 1 else ""
        bad_input(f"{failed[0][0]}: {failed[0][1]}{also}")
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


def sites_text(s: dict) -> str:
    placed = [f"{x['type']} at {x['at_m']:.0f} m" for x in s.get("sites") or []]
    return f" (placed: {', '.join(placed)})" if placed else ""


def print_summary(s: dict) -> None:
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
              f"({rtf:.0f}x real time); failures reached: {len(s['failures'])}" + sites_text(s))


@app.command()
def plot(
    summary: Path = typer.Argument(..., metavar="RUN", help="a run summary (infer-bt run --json) or a recording (.rrd)"),
    out_png: Path = typer.Option(..., "--out", help="PNG to write"),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
) -> None:
    """Draw a run: the route map with the trajectory, detections and recoveries, the score against the band, and the
    events — from the run summary or from its Rerun recording."""
    from ..specfile import read_json
    from ..viz.plot import MAX_SUMMARY_BYTES, RunPicture, plot_run

    out_png = check_outputs((summary,), force, out=out_png)["out"]
    if not os.path.isfile(summary):
        bad_input(f"{summary}: no such file")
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
        bad_input(f"{summary}: not a readable run summary or recording ({type(e).__name__}: {first})")
    plot_run(pic, out_png)
    out.print(Text(f"wrote {out_png}"))


@app.command("sim-serve")
def sim_serve(
    mission_path: str = typer.Argument(..., metavar="MISSION", help="a mission YAML path or a built-in mission"),
    lockstep: bool = typer.Option(False, "--lockstep", help="one control period per command received (the "
                                  "two-process run then equals the in-process one); default: real time, 10 Hz"),
    seed: Optional[int] = typer.Option(None, min=0, max=2**32 - 1, help="override the mission's seed"),
    domain_id: Optional[int] = typer.Option(None, "--domain-id", min=0, max=232,
                                            help="the ROS_DOMAIN_ID (default: the environment's, else 0)"),
    idle_timeout: float = typer.Option(30.0, "--idle-timeout", min=0.1,
                                       help="stop after this long without a command, once commands have come (s)"),
) -> None:
    """Serve the built-in simulator as a ROS 2 robot over DDS: the mission's policy's cameras (three, or one) and
    /odom at 10 Hz on the mission's ros2 topics, /cmd_vel in (a zero Twist stops). Loopback only unless
    CYCLONEDDS_URI says otherwise. Then `infer-bt run MISSION --robot ros2` drives it from another process."""
    try:
        from ..ros2.dds import Node
        from ..ros2.robot import Ros2Topics
        from ..ros2.sim_serve import serve
    except ImportError:
        bad_input("sim-serve: needs the ros2 extra (pip install 'infer-bt[ros2]')")
    mission = mission_arg(mission_path)
    topics = Ros2Topics.of(mission.ros2)
    # a one-camera robot serves its policy's rig; three cameras the default rig, without loading torch to say so
    rig = _policy_rig(mission) if len(topics.cameras) != 3 else None
    if rig is not None and len(topics.cameras) != rig.cameras:
        bad_input(str(mission.error(("ros2", "cameras"), f"{len(topics.cameras)} camera topics for a policy of "
                                    f"{rig.cameras} cameras")))
    with graceful():
        result = serve(mission, seed, lockstep=lockstep, topics=topics, rig=rig, node=Node(domain_id),
                       idle_timeout_s=idle_timeout)
    show(f"sim-serve: {result.reason} after {result.ticks} periods ({result.t_s:.1f} s simulated)"
         + (f"; collided with {result.collision}" if result.collision else "; no collision")
         + (f"; help requested: {result.help}" if result.help else ""))


def _policy_rig(mission):
    """The camera rig of the mission's policy (what the simulator serves it), or None when it cannot be read (the
    run's own checks report that)."""
    from ..ood.model_folder import policy_folder
    from ..policy.train import load_checkpoint

    try:
        return load_checkpoint(policy_folder(mission.policy) / "policy.pt")[0].cfg.rig()
    except (OSError, ValueError, KeyError, RuntimeError):
        return None
