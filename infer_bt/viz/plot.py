"""`infer-bt plot`: a run as a picture — the route map with the trajectory and what happened where, the detector's
score against the band over time, and the events. Draws from a run summary (``--json``) or a Rerun recording."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..output_files import write_atomic
from ..robot import CONTROL_DT

MARKERS = {"ood_detected": ("v", "#f0a000", "detected"), "recovered": ("o", "#2ca02c", "recovered"),
           "get_help": ("X", "#d62728", "get_help"), "collision": ("*", "#000000", "collision"),
           "blocked": ("s", "#9467bd", "guard stop")}
EVENT_ROWS = ("ood_detected", "recovery_action", "blocked", "recovered", "get_help", "collision", "leg_done")


@dataclass
class RunPicture:
    """What the plot needs, from either source."""

    title: str
    walls: list[tuple[np.ndarray, np.ndarray, str]]  # (a, b, "failure" | "wall" | "other")
    path: np.ndarray
    sites: list[dict]
    t: np.ndarray
    pose: np.ndarray
    score: np.ndarray
    bound: np.ndarray
    ood: np.ndarray
    events: list[dict]

    @staticmethod
    def from_summary(summary: dict) -> "RunPicture":
        from ..sim.failures import place_dead_end, place_local_minimum
        from ..sim.spec import WorldSpec
        from ..sim.world import Kind, build_world

        track = summary.get("track") or {}
        if not track.get("t_s") or not summary.get("world"):
            raise ValueError("the summary has no track or world (written by --driver expert, or an older version)")
        world = build_world(WorldSpec.model_validate(summary["world"]), summary["seed"])
        for s in summary.get("sites", []):  # the failure geometry the run placed (the world spec has none of it)
            if s["type"] == "dead_end":
                place_dead_end(world, s["at_m"])
            elif s["type"] == "local_minimum":
                place_local_minimum(world, s["at_m"], s["side"])
        kinds = {Kind.BARRIER: "failure", Kind.FAILURE_CLUTTER: "failure", Kind.WALL: "wall"}
        walls = [(a, b, kinds.get(Kind(int(k)), "other")) for a, b, k in zip(world.seg_a, world.seg_b, world.seg_kind)]
        none = lambda xs: np.array([np.nan if v is None else v for v in xs], float)  # noqa: E731
        return RunPicture(f"{summary['mission']} · {summary['tree']} · seed {summary['seed']}: {summary['outcome']}",
                          walls, world.route.pts, summary.get("sites", []), np.array(track["t_s"]), np.array(track["pose"]),
                          none(track["score"]), none(track["bound"]), np.array([bool(v) for v in track["ood"]]),
                          summary["events"])

    @staticmethod
    def from_recording(path: str | Path) -> "RunPicture":
        from .recording import Recording

        rec = Recording.read(path)
        walls_static = rec.static.get("map/world/walls", {})
        if "map/robot" not in rec.rows or not walls_static:
            raise ValueError("not an infer-bt recording (no map/robot or map/world)")
        colours = walls_static.get("LineStrips2D:colors") or []
        walls = []
        for i, strip in enumerate(walls_static["LineStrips2D:strips"]):
            rgba = colours[i] if i < len(colours) else 0
            kind = "failure" if (rgba >> 24) == 230 and ((rgba >> 16) & 255) == 40 else "wall" if (rgba >> 24) == 90 else "other"
            walls.append((np.array(strip[0]), np.array(strip[1]), kind))
        path_pts = np.array(rec.static.get("map/world/path", {}).get("LineStrips2D:strips", [[[0, 0]]])[0])
        fail = rec.static.get("map/world/failures", {})
        sites = [{"xy": xy, "type": label} for xy, label in zip(fail.get("Points2D:positions", []), fail.get("Points2D:labels", []))]
        origins = rec.column("map/robot", "Arrows2D:origins")
        vectors = rec.column("map/robot", "Arrows2D:vectors")
        ticks = sorted(origins)
        pose = np.array([[*origins[k][0], np.arctan2(vectors[k][0][1], vectors[k][0][0])] for k in ticks])
        series = {name: rec.scalars(f"detector/{name}") for name in ("score", "bound", "ood")}
        get = lambda name: np.array([series[name].get(k, np.nan) for k in ticks], float)  # noqa: E731
        events = []
        for tick, texts in rec.values("events", "TextLog:text"):
            kind, _, detail = texts[0].partition(": ")
            events.append({"t_s": tick * CONTROL_DT, "kind": kind, "detail": detail or None})
        t = np.array(ticks) * CONTROL_DT  # tick k ends at k control periods
        outcome = next((e["detail"] or "" for e in events if e["kind"] == "outcome"), "").split(" — ")[0]
        run = (rec.static.get("run", {}).get("TextDocument:text") or [Path(path).name])[0]
        return RunPicture(f"{run}: {outcome}", walls, path_pts, sites, t, pose, get("score"), get("bound"),
                          get("ood") > 0, [e for e in events if e["kind"] != "outcome"])


def plot_run(pic: RunPicture, out: str | Path, dpi: int = 110) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 6.2))
    grid = fig.add_gridspec(2, 2, width_ratios=[1.15, 1])
    ax = fig.add_subplot(grid[:, 0])
    style = {"failure": ("#d62728", 2.0), "wall": ("#555555", 0.8), "other": ("#a08060", 0.8)}
    for a, b, kind in pic.walls:
        c, lw = style[kind]
        ax.plot([a[0], b[0]], [a[1], b[1]], color=c, lw=lw)
    ax.plot(pic.path[:, 0], pic.path[:, 1], color="#e8c040", lw=1.2, ls="--", label="path")
    ax.plot(pic.pose[:, 0], pic.pose[:, 1], color="#1f3fbf", lw=1.6, label="robot")
    for s in pic.sites:
        ax.annotate(s["type"], s["xy"], textcoords="offset points", xytext=(6, 6), fontsize=8, color="#d62728")
    for kind, (m, c, label) in MARKERS.items():
        ts = [e["t_s"] for e in pic.events if e["kind"] == kind]
        if ts:
            idx = np.clip(np.searchsorted(pic.t, np.array(ts) - 1e-6), 0, len(pic.t) - 1)
            ax.scatter(pic.pose[idx, 0], pic.pose[idx, 1], marker=m, s=70, color=c, zorder=5, label=label)
    ax.set_aspect("equal")
    ax.set_title(pic.title, fontsize=11)
    ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")

    ax2 = fig.add_subplot(grid[0, 1])
    ax2.plot(pic.t, pic.score, color="#1f77b4", lw=1.0, label="score")
    ax2.plot(pic.t, pic.bound, color="#d62728", lw=1.2, label="band bound")
    top = float(np.nanmax(np.r_[pic.score, pic.bound, 1.0]))
    if np.isfinite(pic.bound).any():  # a blackout scores ~7x the band: clip so the nominal part stays readable
        top = min(top, 3.0 * float(np.nanmedian(pic.bound)))
    ax2.fill_between(pic.t, 0, top * 1.08, where=pic.ood, color="#f0a000", alpha=0.3, step="mid", label="above the band")
    ax2.set_ylim(0, top * 1.08)
    ax2.set_ylabel("score")
    ax2.legend(loc="upper left", fontsize=8)
    ax2.set_title("detector score against the conformal band", fontsize=10)

    ax3 = fig.add_subplot(grid[1, 1], sharex=ax2)
    for row, kind in enumerate(EVENT_ROWS):
        ev = [e for e in pic.events if e["kind"] == kind]
        ax3.scatter([e["t_s"] for e in ev], [row] * len(ev), marker="|", s=200, color=f"C{row}")
        for e in ev if kind == "recovery_action" else []:
            ax3.annotate(e["detail"], (e["t_s"], row), textcoords="offset points", xytext=(2, 5), fontsize=7, rotation=30)
    ax3.set_yticks(range(len(EVENT_ROWS)), EVENT_ROWS, fontsize=8)
    ax3.set_ylim(-0.7, len(EVENT_ROWS) - 0.3)
    ax3.set_xlabel("simulated time (s)")
    ax3.set_title("events", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_atomic(out, buf.getvalue())


def plot_summary(summary: dict, out: str | Path, dpi: int = 110) -> None:
    plot_run(RunPicture.from_summary(summary), out, dpi)
