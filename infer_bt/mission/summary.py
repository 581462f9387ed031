"""The run summary (contract in DESIGN.md) and the per-tick trace, built as a run goes."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..specfile import write_atomic

OUTCOMES = ("completed", "help_requested", "collision", "timeout", "aborted", "error")


@dataclass
class RunRecord:
    """Accumulates what a run did; `as_dict` gives the contract's JSON object."""

    mission: str
    tree: str
    seed: int
    policy: str
    outcome: str = "aborted"
    reason: str | None = None
    legs: list[dict] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    distance_m: float = 0.0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    ticks: int = 0

    def event(self, t_s: float, kind: str, detail: str | None = None) -> None:
        self.events.append({"t_s": round(t_s, 2), "kind": kind, "detail": detail})

    def _first(self, kind: str) -> float | None:
        return next((e["t_s"] for e in self.events if e["kind"] == kind), None)

    def as_dict(self) -> dict[str, Any]:
        return {
            "mission": self.mission, "tree": self.tree, "seed": self.seed, "policy": self.policy,
            "outcome": self.outcome, "reason": self.reason, "legs": self.legs, "failures": self.failures,
            "events": self.events,
            "first_detection_s": self._first("ood_detected"), "recovered_s": self._first("recovered"),
            "help_s": self._first("get_help"),
            "distance_m": round(self.distance_m, 2), "sim_time_s": round(self.sim_time_s, 2),
            "wall_time_s": round(self.wall_time_s, 3), "ticks": self.ticks,
        }

    def write(self, path: str | Path) -> None:
        write_atomic(path, json.dumps(self.as_dict(), indent=2))


class TraceWriter:
    """Writes the per-tick trace (one JSON object per line) to a temporary file, renamed into place on close."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp")
        self.f: TextIO = open(self.tmp, "w")

    def write(self, row: dict) -> None:
        self.f.write(json.dumps(row, separators=(",", ":")) + "\n")

    def close(self) -> None:
        self.f.close()
        self.tmp.replace(self.path)
