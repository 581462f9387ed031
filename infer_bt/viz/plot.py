"""`infer-bt plot`: a run as a picture — the route map with the trajectory and what happened where, the detector's
score against the band over time, and the events. Draws from a run summary (``--json``) or a Rerun recording."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..output_files import write_atomic
from ..robot import CONTROL_DT
from ..specfile import finite_number, printable

MARKERS = {"ood_detected": ("v", "#f0a000", "detected"), "recovered": ("o", "#2ca02c", "recovered"),
           "get_help": ("X", "#d62728", "get_help"), "collision": ("*", "#000000", "collision"),
           "blocked": ("s", "#9467bd", "guard stop")}
EVENT_ROWS = ("ood_detected", "recovery_action", "blocked", "recovered", "get_help", "collision", "leg_done")


MAX_SUMMARY_BYTES = 512_000_000  # a ten-hour run's summary is about 60 MB
MAX_PLOT_EVENTS = 20_000  # a 300 m run logs about 100
MAX_PLOT_TICKS = 2_000_000  # ten simulated hours at 10 Hz, the longest a leg may run, with room
MAX_PLOT_WORLD_M = 5_000.0  # longer worlds take minutes to rebuild; the plot refuses them
MAX_PLOT_WALLS = 500_000


def check_summary(summary: dict) -> None:
    """A run summary's shape, checked before anything is built from it: ValueError naming the first bad key. The
    plot's work is capped (events, ticks, world length), so a damaged or enormous summary is refused, not drawn."""
    from pydantic import ValidationError

    from ..sim.spec import WorldSpec

    for key in ("mission", "tree", "outcome"):
        if not isinstance(summary.get(key), str):
            raise ValueError(f"{key}: must be text")
    seed = summary.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
        raise ValueError("seed: must be a whole number from 0 to 2^32 - 1")
    world = summary.get("world")
    if not isinstance(world, dict):
        raise ValueError("world: no world (a summary written by --driver expert, or an older version)")
    try:
        spec = WorldSpec.model_validate(world)
    except ValidationError as e:
        err = e.errors()[0]
        raise ValueError(f"world.{'.'.join(map(str, err['loc']))}: {err['msg']}") from None
    if spec.length_m > MAX_PLOT_WORLD_M:
        raise ValueError(f"world: {spec.length_m:g} m long; the plot draws worlds up to {MAX_PLOT_WORLD_M:g} m")
    track = summary.get("track")
    if not isinstance(track, dict) or not isinstance(track.get("t_s"), list) or not track["t_s"]:
        raise ValueError("track: no track (a summary written by --driver expert, or an older version)")
    n = len(track["t_s"])
    if n > MAX_PLOT_TICKS:
        raise ValueError(f"track: {n:,} ticks, more than the {MAX_PLOT_TICKS:,} a plot draws")
    for key in ("t_s", "pose", "score", "bound", "ood"):
        v = track.get(key)
        if not isinstance(v, list) or len(v) != n:
            raise ValueError(f"track.{key}: must be a list of {n} values, one per tick")
    if not all(finite_number(x) for x in track["t_s"]):
        raise ValueError("track.t_s: must be finite numbers")
    if not all(isinstance(p, list) and len(p) == 3 and all(finite_number(x) for x in p) for p in track["pose"]):
        raise ValueError("track.pose: must be [x, y, yaw] per tick, finite numbers")
    for key in ("score", "bound"):
        if not all(x is None or finite_number(x) for x in track[key]):
            raise ValueError(f"track.{key}: must be numbers or null")
    if not all(isinstance(x, bool) for x in track["ood"]):
        raise ValueError("track.ood: must be true or false per tick")
    events = summary.get("events")
    if not isinstance(events, list):
        raise ValueError("events: must be a list")
    if len(events) > MAX_PLOT_EVENTS:
        raise ValueError(f"events: {len(events):,} events, more than the {MAX_PLOT_EVENTS:,} a plot draws")
    for i, e in enumerate(events):
        if not isinstance(e, dict) or not isinstance(e.get("kind"), str) or not finite_number(e.get("t_s")) or \
                not (e.get("detail") is None or isinstance(e.get("detail"), str)):
            raise ValueError(f"events.{i}: must be an object with a kind, a time t_s and an optional detail")
    sites = summary.get("sites", [])
    if not isinstance(sites, list) or len(sites) > 1000:
        raise ValueError("sites: must be a list of at most 1000 sites")
    for i, site in enumerate(sites):
        if not isinstance(site, dict) or not isinstance(site.get("type"), str):
            raise ValueError(f"sites.{i}: must be an object with a type")
        if site["type"] in ("dead_end", "local_minimum"):
            at = site.get("at_m")
            if not finite_number(at) or not 0 <= at <= spec.length_m:
                raise ValueError(f"sites.{i}.at_m: must be a route distance from 0 to {spec.length_m:g} m")
            if site["type"] == "local_minimum" and site.get("side") not in ("left", "right"):
                raise ValueError(f"sites.{i}.side: must be left or right")
        xy = site.get("xy")
        if not (isinstance(xy, list) and len(xy) == 2 and all(finite_number(x) for x in xy)):
            raise ValueError(f"sites.{i}.xy: must be [x, y]")


def _label(text: str) -> str:
    """Text for a matplotlib label: control characters escaped and ``$`` taken literally (not mathtext)."""
    return printable(text).replace("$", r"\$")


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

        check_summary(summary)
        track = summary["track"]
        world = build_world(WorldSpec.model_validate(summary["world"]), summary["seed"])
        for s in summary.get("sites", []):  # the failure geometry the run placed (the world spec has none of it)
            if s["type"] == "dead_end":
                place_dead_end(world, s["at_m"])
            elif s["type"] == "local_minimum":
                place_local_minimum(world, s["at_m"], s["side"])
        kinds = {Kind.BARRIER: "failure", Kind.FAILURE_CLUTTER: "failure", Kind.WALL: "wall"}
        walls = [(a, b, kinds.get(Kind(int(k)), "other")) for a, b, k in zip(world.seg_a, world.seg_b, world.seg_kind)]
        none = lambda xs: np.array([np.nan if v is None else v for v in xs], float)  # noqa: E731
        return RunPicture(_label(f"{summary['mission']} · {summary['tree']} · seed {summary['seed']}: {summary['outcome']}"),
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
        if len(walls_static["LineStrips2D:strips"]) > MAX_PLOT_WALLS:
            raise ValueError(f"more than {MAX_PLOT_WALLS:,} walls: not a recording a plot draws")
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
        if len(events) > MAX_PLOT_EVENTS or len(ticks) > MAX_PLOT_TICKS:
            raise ValueError(f"{len(events):,} events over {len(ticks):,} ticks, more than a plot draws "
                             f"({MAX_PLOT_EVENTS:,} events, {MAX_PLOT_TICKS:,} ticks)")
        return RunPicture(_label(f"{run}: {outcome}"), walls, path_pts, sites, t, pose, get("score"), get("bound"),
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
        ax.annotate(_label(s["type"]), s["xy"], textcoords="offset points", xytext=(6, 6), fontsize=8, color="#d62728")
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
            ax3.annotate(_label(e["detail"] or ""), (e["t_s"], row), textcoords="offset points", xytext=(2, 5), fontsize=7, rotation=30)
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
