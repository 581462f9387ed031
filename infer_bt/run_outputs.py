"""One run of a mission with everything it writes: the observers (Rerun, the live view), the summary, the trace, the
trajectory map; a write that fails (a disk that filled during the run) is reported, never raised, after every other
output is written.

`infer-bt run` is a thin client of `run_with_outputs`: it parses the options, checks the outputs, calls it and prints.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .mission.realtime import STALE_S
from .mission.summary import RunRecord
from .output_files import write_atomic
from .signals import graceful
from .sim.preview import png_bytes, run_map


@dataclass
class RunOutputs:
    """Where a run writes (None: not written) and how it is watched.

    Attributes:
        json, trace, preview, rerun: the summary, one JSON line per tick, the trajectory map (PNG), the recording.
        rerun_serve, rerun_connect: serve the recording live on localhost, or stream it to a running viewer.
        live_console: a rich console for the live terminal view (None: no live view).
    """

    json: Path | None = None
    trace: Path | None = None
    preview: Path | None = None
    rerun: Path | None = None
    rerun_serve: bool = False
    rerun_connect: str | None = None
    live_console: object | None = None
    bag: Path | None = None  # a ROS 2 bag of the run (the ros2 extra)


@dataclass
class RunResult:
    """A finished run: its record, the summary dict, what could not be written ``[(path, why)]``, viewer URLs."""

    record: RunRecord
    summary: dict
    failed: list[tuple[Path, str]] = field(default_factory=list)
    urls: dict[str, str] = field(default_factory=dict)


class StatusPublisher:
    """An observer that publishes the tree's status every tick on a robot that offers it (``publish_status``): the
    active node, every ticked node's status, the score against the bound, the OOD bins, the outcome once it ends."""

    def __init__(self, robot):
        self.robot = robot
        self.names: dict | None = None  # node id -> its name in the tree

    def on_tick(self, runner) -> None:
        p = runner.perception()
        if self.names is None:
            self.names = {n.id: n.name.rsplit(".", 1)[-1] for n in runner.root.iterate()}
        visited = runner.snapshot.visited  # the nodes ticked this tick and their statuses
        status = {"t_s": round(runner.robot.t, 2), "active": runner.active(), "leg": runner.leg_i,
                  "statuses": {self.names.get(i, str(i)): s.value for i, s in visited.items()},
                  "score": None if p is None else round(float(p.score), 4),
                  "bound": None if p is None else round(float(p.bound), 4),
                  "ood_bins": None if p is None else [bool(b) for b in p.bin_ood],
                  "outcome": runner.rec.outcome if runner.done else None}
        self.robot.publish_status(json.dumps(status))


def run_with_outputs(mission, tree: str | None, seed: int | None, outputs: RunOutputs, driver: str = "tree",
                note: Callable[[str, str], None] = lambda line, kind: None, robot=None,
                realtime: bool | None = None, stale_s: float = STALE_S) -> RunResult:
    """Run ``mission`` (``driver``: ``tree``, the executive, or ``expert``, the privileged reference) and write its
    outputs, on ``robot`` (None: the built-in simulator). ``note(line, kind)`` hears what the user should know
    before the run ends: the tree's warnings
    (``warning``), mission values the tree does not take (``note``) and where to watch the recording (``url``).
    Ctrl-C and SIGTERM stop the robot and end the run as aborted (`signals.graceful`)."""
    trajectory: list = []
    observers: list = []
    runner = None
    urls: dict[str, str] = {}
    if driver == "expert":
        from .mission.expert_run import run_expert

        with graceful():
            rec, robot = run_expert(mission, seed, trace=outputs.trace,
                                    on_tick=lambda r: trajectory.append(r.pose[:2].copy()))
    else:
        from .mission.runner import MissionRunner, mission_tree

        src, dropped = mission_tree(mission, tree)  # bad input (exit 2) before a recording or a view is opened
        for line in src.warnings:
            note(line, "warning")
        if dropped:
            note(f"{src.path}: tree {src.name!r} does not declare {', '.join(dropped)}; the mission's values for them "
                 "are not used", "note")
        if outputs.rerun or outputs.rerun_serve or outputs.rerun_connect:
            from .viz.rerun_log import RerunLogger

            observers.append(RerunLogger(save=outputs.rerun, serve=outputs.rerun_serve, connect=outputs.rerun_connect))
            urls = dict(observers[-1].urls)
            for kind, url in urls.items():
                note(f"Rerun {kind}: {url}", "url")
        if outputs.live_console is not None:
            from .viz.live import LiveView

            observers.append(LiveView(console=outputs.live_console))
        if outputs.bag is not None:
            from .ros2.bag import BagRecorder

            observers.append(BagRecorder(outputs.bag, getattr(robot, "topics", None)))
        if robot is not None and hasattr(robot, "publish_status"):
            observers.append(StatusPublisher(robot))
        runner = MissionRunner(mission, tree, seed, trace=outputs.trace, observers=observers, source=(src, dropped),
                               robot=robot, realtime=realtime, stale_s=stale_s)
        with graceful(runner.request_stop):
            rec, robot = runner.run(), runner.robot
        trajectory = [p[:2] for p in rec.track["pose"]]
    summary = rec.as_dict()
    recorder = next((o for o in observers if hasattr(o, "save_path")), None)
    bag = next((o for o in observers if type(o).__name__ == "BagRecorder"), None)
    failed = [(p, w.error) for p, w in ((outputs.trace, getattr(runner, "writer", None)), (outputs.rerun, recorder),
                                        (outputs.bag, bag))
              if w is not None and w.error]

    def draw_map(path: Path) -> None:
        if getattr(robot, "world", None) is None:
            raise OSError("a robot without a simulated world has no map to draw")
        write_atomic(path, png_bytes(run_map(robot, np.array(trajectory) if trajectory else None)))

    for path, write in ((outputs.json, rec.write), (outputs.preview, draw_map)):
        if path is not None:
            try:
                write(path)
            except OSError as e:
                failed.append((path, f"cannot write: {e.strerror or e}"))
    return RunResult(rec, summary, failed, urls)
