"""`RerunLogger`: one Rerun recording per run — cameras and heatmap, detector series, commands, map, tree, events.

Entities (timelines ``tick`` and ``sim_time``):

===========================  ====================================================================================
``cameras/rgb``              the three cameras side by side (JPEG), ``cameras/heatmap`` the heatmap (distance map or
                             Grad-CAM) overlaid on them
``detector/score``, ``/bound``, ``/kl``, ``/ood``   the detector's score against the band, the paper's KL, the flag
``detector/onset``, ``/onset_bound``   the onset channel: the score over its recent level, against its own bound
``detector/change``, ``/change_bound``   the change channel: what the previous frame cannot explain, against its bound
``detector/bins/{left,middle,right}``   bin scores (a bin is OOD above 1)
``command/v``, ``command/omega``   what was sent to the robot
``map/world`` (static), ``map/robot``, ``map/trajectory``   the top-down map, the robot and where it has been
``tree/graph``               the behaviour tree, nodes coloured by this tick's status (from the visited set)
``tree/status``              every node's status this tick, as text (``name: STATUS``), and ``tree/text`` the tree
``events``                   detections, recovery actions, recoveries, help requests (with the reason), collisions, legs
===========================  ====================================================================================

The logger only reads the runner after each tick; it never changes what the run does.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import cv2
import numpy as np
import py_trees
import rerun as rr
import rerun.blueprint as rrb

from ..bt.services import Event
from ..output_files import commit, discard, free_bytes, temporary
from ..sim.world import Kind
from .tree_layout import TreeLayout

EVENT_LEVELS = {"ood_detected": "WARN", "collision": "ERROR", "get_help": "ERROR", "recovery_action": "INFO",
                "recovered": "INFO", "leg_done": "INFO", "blocked": "WARN", "guard": "INFO"}
KIND_COLOURS = {Kind.WALL: (90, 90, 90), Kind.BARRIER: (230, 40, 40), Kind.FAILURE_CLUTTER: (230, 40, 40)}


def blueprint() -> rrb.Blueprint:
    """The default layout: what the robot saw and how the detector read it on the left; map, tree and events right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="cameras", origin="cameras/rgb"),
                rrb.Spatial2DView(name="heatmap of the score", origin="cameras/heatmap"),
                rrb.TimeSeriesView(name="score vs band", origin="detector", contents=["detector/score", "detector/bound", "detector/ood"]),
                rrb.TimeSeriesView(name="onset and change vs their bounds",
                                   contents=["detector/onset", "detector/onset_bound", "detector/change",
                                             "detector/change_bound"]),
                rrb.TimeSeriesView(name="bins and commands", contents=["detector/bins/**", "command/**"]),
                row_shares=[1, 1, 1.3, 0.8, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="map", origin="map"),
                rrb.GraphView(name="behaviour tree", origin="tree/graph"),
                rrb.Horizontal(rrb.TextLogView(name="events", origin="events"), rrb.TextDocumentView(name="tree", origin="tree/text")),
                row_shares=[1.2, 1.2, 1],
            ),
            column_shares=[1, 1.2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def heatmap_overlay(images: np.ndarray, heatmap: np.ndarray | None, alpha: float = 0.5) -> np.ndarray:
    """The score's heatmap (normalised to its own max) in a jet colour map over the three cameras side by side."""
    strip = np.concatenate(list(images), axis=1)
    if heatmap is None or not np.isfinite(heatmap).all() or heatmap.max() <= 0:
        return strip
    h = cv2.resize(heatmap.astype(np.float32) / float(heatmap.max()), (strip.shape[1], strip.shape[0]))
    jet = cv2.applyColorMap((h * 255).astype(np.uint8), cv2.COLORMAP_JET)[:, :, ::-1]
    return (strip * (1 - alpha) + jet * alpha).astype(np.uint8)


FREE_CHECK_TICKS = 10  # how often a file recording checks the room left on its disk
RECORDING_MIN_FREE_BYTES = 4_000_000  # rerun writes in chunks of about 1 MB; below this the recording is dropped
_FILE_STREAM: list = []  # [stream, busy]: one recording stream reused for every file recording of this process


def _file_stream() -> "rr.RecordingStream":
    """The process's stream for file recordings. rerun-sdk keeps about 3 MB of every RecordingStream it ever made
    (a soak of many runs in one process grew run after run), while one stream saved to file after file does not
    grow; so file recordings share one (each file is still a whole recording: statics and blueprint are sent again).
    A logger opened while another is still recording gets a fresh stream."""
    if _FILE_STREAM and not _FILE_STREAM[1]:
        _FILE_STREAM[1] = True
        return _FILE_STREAM[0]
    stream = rr.RecordingStream("infer_bt", make_default=False)
    if not _FILE_STREAM:
        _FILE_STREAM[:] = [stream, True]
    return stream


class RerunLogger:
    """A run observer that writes a Rerun recording.

    Args:
        save: write the recording to this ``.rrd`` file (atomically: a temporary file renamed at the end).
        serve: serve it live over gRPC on localhost (and a web viewer); the URLs are in ``urls``.
        connect: stream it to a running viewer at this gRPC URL.
        jpeg_quality: camera and heatmap images are JPEG-compressed at this quality (0: raw).
        text_every: log the tree's text view every this many ticks (and whenever the active node changes).
    """

    def __init__(self, save: str | Path | None = None, serve: bool = False, connect: str | None = None,
                 jpeg_quality: int = 85, text_every: int = 10, web_port: int | None = None, grpc_port: int | None = None):
        shared = bool(save) and not serve and not connect
        self.rec = _file_stream() if shared else rr.RecordingStream("infer_bt", make_default=False)
        self.shared = shared and bool(_FILE_STREAM) and self.rec is _FILE_STREAM[0]
        self.save_path = Path(save) if save else None
        self.tmp = None
        self.error: str | None = None  # why the file recording was dropped (a full disk), for the command to report
        self.urls: dict[str, str] = {}
        if self.save_path:
            fd, self.tmp = temporary(self.save_path)  # unique, never through a link; rerun writes into it
            os.close(fd)
            self.rec.save(self.tmp, default_blueprint=blueprint())
        if serve:
            url = self.rec.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint())
            self.urls["grpc"] = url
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=url)
            self.urls["web"] = f"http://localhost:{web_port or 9090}/?url={url}"
        if connect:
            self.rec.connect_grpc(connect, default_blueprint=blueprint())
        self.jpeg_quality = jpeg_quality
        self.text_every = text_every
        self.layout: TreeLayout | None = None
        self.trajectory: list[tuple[float, float]] = []
        self.last_active = None
        self.n_sites = 0
        self.pending: list[Event] = []

    # --- observer hooks -------------------------------------------------------------------------------------
    def on_start(self, runner) -> None:
        rec = self.rec
        self.layout = TreeLayout.of(runner.root)
        rec.log("run", rr.TextDocument(f"{runner.mission.name} · {runner.rec.tree} · seed {runner.seed}"), static=True)
        rec.log("tree/graph", rr.GraphEdges(self.layout.edges, graph_type="directed"), static=True)
        if runner.robot.world is not None:  # a simulated world to draw (a real robot has none)
            self._log_world(runner.robot.world)
        rec.log("detector/score", rr.SeriesLines(colors=[[40, 110, 230]], names=["score"], widths=[2]), static=True)
        rec.log("detector/bound", rr.SeriesLines(colors=[[230, 60, 60]], names=["band bound"], widths=[2]), static=True)
        rec.log("detector/kl", rr.SeriesLines(colors=[[150, 150, 150]], names=["KL"]), static=True)
        rec.log("detector/ood", rr.SeriesLines(colors=[[250, 170, 0]], names=["OOD flag"]), static=True)
        rec.log("detector/onset", rr.SeriesLines(colors=[[40, 110, 230]], names=["onset (score / recent level)"]), static=True)
        rec.log("detector/onset_bound", rr.SeriesLines(colors=[[230, 60, 60]], names=["onset bound"]), static=True)
        rec.log("detector/change", rr.SeriesLines(colors=[[20, 160, 160]], names=["change (unexplained by the last frame)"]),
                static=True)
        rec.log("detector/change_bound", rr.SeriesLines(colors=[[230, 120, 60]], names=["change bound"]), static=True)
        for name, c in zip(("left", "middle", "right"), ((60, 180, 75), (200, 200, 60), (160, 60, 200))):
            rec.log(f"detector/bins/{name}", rr.SeriesLines(colors=[c], names=[f"bin {name}"]), static=True)
        rec.log("command/v", rr.SeriesLines(colors=[[40, 40, 40]], names=["v (m/s)"]), static=True)
        rec.log("command/omega", rr.SeriesLines(colors=[[120, 120, 255]], names=["ω (rad/s)"]), static=True)

    def _log_world(self, world) -> None:
        self._log_walls(world)
        rec = self.rec
        if len(world.cyl_c):
            rec.log("map/world/posts", rr.Points2D(world.cyl_c, radii=world.cyl_r, colors=[(60, 140, 60)]), static=True)
        rec.log("map/world/path", rr.LineStrips2D([world.route.pts], colors=[(230, 190, 60)], radii=0.05), static=True)
        self._log_sites(world)

    def _log_walls(self, world) -> None:
        strips, colours = [], []
        for a, b, k in zip(world.seg_a, world.seg_b, world.seg_kind):
            strips.append([a.tolist(), b.tolist()])
            colours.append(KIND_COLOURS.get(Kind(int(k)), (140, 110, 80)))
        self.rec.log("map/world/walls", rr.LineStrips2D(strips, colors=colours, radii=0.04), static=True)

    def _log_sites(self, world) -> None:
        sites = world.sites
        self.n_sites = len(sites)
        if sites:
            self.rec.log("map/world/failures", rr.Points2D([s["xy"] for s in sites], radii=0.4, colors=[(230, 40, 40)],
                                                           labels=[s["type"] for s in sites]), static=True)

    def on_tick(self, runner) -> None:
        rec = self.rec
        robot, p = runner.robot, runner.perception()
        if self.tmp is not None and robot.ticks % FREE_CHECK_TICKS == 0:
            free = free_bytes(self.tmp.parent)
            if free < RECORDING_MIN_FREE_BYTES:
                self._abandon(f"cannot write: the filesystem is full ({free:,} bytes free); the recording was dropped")
        if self.error is not None:
            return
        rec.set_time("tick", sequence=robot.ticks)
        rec.set_time("sim_time", duration=robot.t)
        if robot.world is not None and len(robot.world.sites) != self.n_sites:  # a failure placed by time
            self._log_sites(robot.world)
            self._log_walls(robot.world)
        obs = runner.services.observation
        if obs is not None:
            strip = np.concatenate(list(obs.images), axis=1)
            over = heatmap_overlay(obs.images, None if p is None else p.heatmap)
            for path, img in (("cameras/rgb", strip), ("cameras/heatmap", over)):
                im = rr.Image(img)
                rec.log(path, im.compress(self.jpeg_quality) if self.jpeg_quality else im)
        if p is not None:
            rec.log("detector/score", rr.Scalars(round(p.score, 4)))
            rec.log("detector/bound", rr.Scalars(round(p.bound, 4)))
            rec.log("detector/kl", rr.Scalars(round(p.kl, 4)))
            rec.log("detector/ood", rr.Scalars(float(p.ood) * p.bound))
            if p.onset is not None:
                rec.log("detector/onset", rr.Scalars(round(p.onset, 4)))
                rec.log("detector/onset_bound", rr.Scalars(round(p.onset_bound, 4)))
            if p.change is not None and p.change_bound is not None and np.isfinite(p.change_bound):
                rec.log("detector/change", rr.Scalars(round(p.change, 4)))
                rec.log("detector/change_bound", rr.Scalars(round(p.change_bound, 4)))
            for name, v in zip(("left", "middle", "right"), p.bin_scores):
                rec.log(f"detector/bins/{name}", rr.Scalars(float(v)))
        v, w = runner.guard.last_command
        rec.log("command/v", rr.Scalars(v))
        rec.log("command/omega", rr.Scalars(w))
        x, y, yaw = robot.pose
        self.trajectory.append((float(x), float(y)))
        rec.log("map/robot", rr.Arrows2D(origins=[[x, y]], vectors=[[0.8 * np.cos(yaw), 0.8 * np.sin(yaw)]],
                                         colors=[(20, 20, 220)], radii=0.08))
        if robot.ticks % 5 == 0 or runner.done:
            rec.log("map/trajectory", rr.LineStrips2D([self.trajectory], colors=[(20, 20, 220)], radii=0.04))
        visited = runner.snapshot.visited
        layout = self.layout
        rec.log("tree/graph", rr.GraphNodes(layout.ids, labels=layout.labels, positions=layout.positions,
                                            colors=layout.colours(visited), show_labels=True))
        statuses = layout.statuses(visited)
        rec.log("tree/status", rr.TextDocument("\n".join(f"{i}: {s}" for i, s in zip(layout.ids, statuses))))
        self._flush_events()
        active = runner.active()
        if active != self.last_active or robot.ticks % self.text_every == 0:
            self.last_active = active
            text = py_trees.display.unicode_tree(runner.root, show_status=True, visited=visited)
            rec.log("tree/text", rr.TextDocument(text))

    def on_event(self, ev: Event) -> None:
        self.pending.append(ev)  # logged with the tick it happened in (the tick's time is set in on_tick)

    def _flush_events(self) -> None:
        for ev in self.pending:
            self.rec.log("events", rr.TextLog(f"{ev.kind}: {ev.detail}" if ev.detail else ev.kind,
                                              level=EVENT_LEVELS.get(ev.kind, "INFO")))
        self.pending.clear()

    def on_end(self, runner) -> None:
        if self.error is not None:
            self.close()
            return
        self._flush_events()
        self.rec.log("map/trajectory", rr.LineStrips2D([self.trajectory], colors=[(20, 20, 220)], radii=0.04))
        self.rec.log("events", rr.TextLog(f"outcome: {runner.rec.outcome}" + (f" — {runner.rec.reason}" if runner.rec.reason else ""),
                                          level="ERROR" if runner.rec.outcome != "completed" else "INFO"))
        self.close()

    def _abandon(self, why: str) -> None:
        """Stop recording to the file (a full disk): the temporary is removed, ``error`` says why, and the run goes
        on without its recording."""
        self.error = why
        with contextlib.suppress(RuntimeError, OSError):
            self.rec.disconnect()
        if self.tmp is not None:
            discard(self.tmp)
            self.tmp = None

    def close(self) -> None:
        try:
            if self.error is None:
                self.rec.flush()
            if self.tmp is not None:
                self.rec.disconnect()
                commit(self.tmp, self.save_path)
                self.tmp = None
        except (RuntimeError, OSError) as e:  # rerun's writer thread stops on a write error (ENOSPC)
            self._abandon(f"cannot write: {getattr(e, 'strerror', None) or e}")
        if self.shared:
            _FILE_STREAM[1] = False  # free for the next file recording
            self.shared = False
