"""A stable drawing of a behaviour tree: node positions, edges, and colours by status from the visited set."""

from __future__ import annotations

from dataclasses import dataclass

import py_trees
from py_trees.common import Status

STATUS_COLOURS = {
    Status.SUCCESS: (60, 180, 75),
    Status.FAILURE: (230, 60, 60),
    Status.RUNNING: (70, 130, 230),
    Status.INVALID: (150, 150, 150),
}
NOT_TICKED = (110, 110, 110)


@dataclass
class TreeLayout:
    """Positions fixed once per tree (leaves left to right in tick order, parents centred over their children,
    one row per depth), so the graph does not move while the statuses change."""

    ids: list[str]
    labels: list[str]
    positions: list[tuple[float, float]]
    edges: list[tuple[str, str]]
    nodes: list[py_trees.behaviour.Behaviour]

    @staticmethod
    def of(root: py_trees.behaviour.Behaviour, dx: float = 120.0, dy: float = 90.0) -> "TreeLayout":
        pos: dict[int, tuple[float, float]] = {}
        next_x = [0.0]

        def place(node, depth: int) -> float:
            kids = node.children
            if not kids:
                x = next_x[0]
                next_x[0] += dx
            else:
                xs = [place(c, depth + 1) for c in kids]
                x = (xs[0] + xs[-1]) / 2
            pos[id(node)] = (x, depth * dy)
            return x

        place(root, 0)
        nodes = list(root.iterate())
        ids = [n.name for n in nodes]
        edges = [(n.parent.name, n.name) for n in nodes if n.parent is not None]
        return TreeLayout(ids, [n.name.rsplit(".", 1)[-1] for n in nodes], [pos[id(n)] for n in nodes], edges, nodes)

    def statuses(self, visited: dict) -> list[str]:
        """Each node's status this tick: from the visited set, ``NOT_TICKED`` for nodes the tick did not reach
        (py_trees leaves those at their last, stale status)."""
        return [visited[n.id].value if n.id in visited else "NOT_TICKED" for n in self.nodes]

    def colours(self, visited: dict) -> list[tuple[int, int, int]]:
        return [STATUS_COLOURS[visited[n.id]] if n.id in visited else NOT_TICKED for n in self.nodes]
