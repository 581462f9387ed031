"""`LiveView`: a terminal view of a running mission (rich), refreshed a few times per second of wall time.

It shows the tree with this tick's statuses (from the visited set — untouched nodes are dim, not stale), leg progress,
the score against the band with a short history, the bins, and the last events. It renders at most ``hz`` times per
second whatever the tick rate, so a fast simulated run is not slowed by drawing.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
from py_trees.common import Status
from rich.console import Console, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text
from rich.tree import Tree

from ..bt.services import Event

STYLE = {Status.SUCCESS: "green", Status.FAILURE: "red", Status.RUNNING: "bold cyan", Status.INVALID: "dim"}
SPARK = " ▁▂▃▄▅▆▇█"


def sparkline(values, top: float = 2.0) -> str:
    return "".join(SPARK[min(len(SPARK) - 1, int(max(v, 0.0) / top * (len(SPARK) - 1)))] for v in values)


class LiveView:
    """A run observer drawing to the terminal.

    Args:
        console: where to draw (default: stdout).
        hz: most redraws per second of wall time.
    """

    def __init__(self, console: Console | None = None, hz: float = 4.0):
        self.console = console or Console()
        self.period = 1.0 / hz
        self.live: Live | None = None
        self.last_draw = 0.0
        self.ratio: deque[float] = deque(maxlen=50)
        self.events: deque[str] = deque(maxlen=6)
        self.renders = 0

    def on_start(self, runner) -> None:
        self.live = Live(console=self.console, auto_refresh=False, transient=False)
        self.live.start()

    def on_event(self, ev: Event) -> None:
        self.events.append(f"{ev.t_s:7.1f} s  {ev.kind}" + (f": {ev.detail}" if ev.detail else ""))

    def on_tick(self, runner) -> None:
        p = runner.perception()
        if p is not None:
            self.ratio.append(p.score / p.bound if p.bound > 0 else 0.0)
        now = time.perf_counter()
        if now - self.last_draw >= self.period or runner.done:
            self.last_draw = now
            self.draw(runner, p)

    def on_end(self, runner) -> None:
        if self.live is not None:
            self.draw(runner, runner.perception())
            self.live.stop()
            self.live = None

    # --- rendering ------------------------------------------------------------------------------------------
    def _tree(self, runner) -> Tree:
        visited = runner.snapshot.visited

        def label(node) -> Text:
            name = node.name.rsplit(".", 1)[-1]
            st = visited.get(node.id)
            t = Text(name, style=STYLE[st] if st is not None else "dim")
            if st is not None:
                t.append(f" {st.value}", style=STYLE[st])
                if node.feedback_message and not node.children:
                    t.append(f"  {node.feedback_message[:60]}", style="italic")
            return t

        def add(branch, node) -> None:
            skipped = 0
            for c in node.children:
                if c.id in visited:
                    add(branch.add(label(c)), c)
                else:
                    skipped += 1
            if skipped:  # the tick did not reach them: their py_trees status would be stale
                branch.add(Text(f"… {skipped} not ticked", style="dim"))

        tree = Tree(label(runner.root))
        add(tree, runner.root)
        return tree

    def draw(self, runner, p) -> None:
        if self.live is None:
            return
        robot = runner.robot
        legs = runner.mission.legs
        i = min(runner.leg_i, len(legs) - 1)
        goal = runner.bb.get("goal")
        dist = float(np.hypot(*(robot.pose[:2] - goal[:2]))) if goal is not None else float("nan")
        status = Table.grid(padding=(0, 2))
        status.add_row("mission", f"{runner.mission.name} · {runner.rec.tree} · seed {runner.seed}")
        status.add_row("leg", f"{i + 1}/{len(legs)} {legs[i].name}: {dist:.1f} m to its goal, "
                              f"{robot.t - runner.leg_t0:.0f}/{legs[i].time_budget_s:g} s")
        status.add_row("time", f"{robot.t:.1f} s simulated, {robot.distance_m:.1f} m driven")
        if p is not None:
            flag = Text(" OOD ", style="bold white on red") if p.ood else Text(" ok ", style="bold black on green")
            status.add_row("score", Text.assemble(f"{p.score:7.1f} / band {p.bound:6.1f} ", flag))
            status.add_row("history", Text(sparkline(self.ratio), style="yellow") + Text("  (score / band, top = 2×)", style="dim"))
            bins = Text()
            for name, s, hot in zip(("L", "M", "R"), p.bin_scores, p.bin_ood):
                bins.append(f"{name} {s:4.2f}  ", style="bold red" if hot else "")
            status.add_row("bins", bins)
        events = Text("\n".join(self.events) or "—")
        body = Group(status, Panel(self._tree(runner), title="tree", border_style="blue"),
                     Panel(events, title="events", border_style="magenta"))
        self.live.update(body, refresh=True)
        self.renders += 1
