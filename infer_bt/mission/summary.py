"""The run summary (contract in DESIGN.md) and the per-tick trace, built as a run goes."""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ..output_files import commit, discard, temporary, write_atomic

OUTCOMES = ("completed", "help_requested", "collision", "timeout", "aborted", "error")
TRACK_KEYS = ("t_s", "pose", "score", "bound", "kl", "ood")


@dataclass
class RunRecord:
    """Accumulates what a run did; `as_dict` gives the contract's JSON object."""

    mission: str
    tree: str
    seed: int
    policy: str
    detector: str | None = None
    outcome: str = "aborted"
    reason: str | None = None
    legs: list[dict] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    distance_m: float = 0.0
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0
    ticks: int = 0
    step_ms: float | None = None  # mean wall time of the policy's step (forward, detector, alarm)
    # additive to the contract: what `infer-bt plot` draws from (the world is rebuilt from its spec and seed)
    world: dict | None = None
    sites: list[dict] = field(default_factory=list)
    track: dict[str, list] = field(default_factory=lambda: {k: [] for k in TRACK_KEYS})
    ground_truth: bool = True  # False: a robot without a simulator's ground truth (no collisions, no failure events)
    realtime: dict | None = None  # on a robot: the control rate held (`RateKeeper.summary`: ticks, overruns)
    realism: dict | None = None  # a simulated robot with flaws: the preset, and how the route was tracked

    def track_tick(self, t_s: float, pose, score: float | None, bound: float | None, kl: float | None, ood: bool | None) -> None:
        tr = self.track
        tr["t_s"].append(round(t_s, 2))
        tr["pose"].append([round(float(pose[0]), 3), round(float(pose[1]), 3), round(float(pose[2]), 3)])
        tr["score"].append(None if score is None else round(score, 3))
        tr["bound"].append(None if bound is None else round(bound, 3))
        tr["kl"].append(None if kl is None else round(kl, 3))
        tr["ood"].append(ood)

    def event(self, t_s: float, kind: str, detail: str | None = None) -> None:
        self.events.append({"t_s": round(t_s, 2), "kind": kind, "detail": detail})

    def _first(self, kind: str) -> float | None:
        return next((e["t_s"] for e in self.events if e["kind"] == kind), None)

    def as_dict(self) -> dict[str, Any]:
        return {
            "mission": self.mission, "tree": self.tree, "seed": self.seed, "policy": self.policy,
            "detector": self.detector,
            "outcome": self.outcome, "reason": self.reason, "legs": self.legs, "failures": self.failures,
            "events": self.events,
            "first_detection_s": self._first("ood_detected"), "recovered_s": self._first("recovered"),
            "help_s": self._first("get_help"),
            "distance_m": round(self.distance_m, 2), "sim_time_s": round(self.sim_time_s, 2),
            "wall_time_s": round(self.wall_time_s, 3), "ticks": self.ticks, "step_ms": self.step_ms,
            "world": self.world, "sites": self.sites, "track": self.track,
            **({} if self.ground_truth else {"ground_truth": False}),  # additive: said only when there was none
            **({"realtime": self.realtime} if self.realtime is not None else {}),  # additive: on a robot
            **({"realism": self.realism} if self.realism is not None else {}),  # additive: under flaws
        }

    def write(self, path: str | Path) -> None:
        write_atomic(path, json.dumps(self.as_dict(), indent=2))


class TraceWriter:
    """Writes the per-tick trace (one JSON object per line) to a unique temporary file, renamed into place on close.

    A write that fails (a full disk) does not stop the run: the trace is dropped, its temporary removed, and
    ``error`` says why, for the command to report once the run's other outputs are written."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        fd, self.tmp = temporary(self.path)
        self.f: TextIO | None = os.fdopen(fd, "w")
        self.error: str | None = None

    def write(self, row: dict) -> None:
        if self.f is None:
            return
        try:
            self.f.write(json.dumps(row, separators=(",", ":")) + "\n")
        except OSError as e:
            self._drop(e)

    def _drop(self, e: OSError) -> None:
        self.error = f"cannot write: {e.strerror or e}"
        if self.f is not None:
            with contextlib.suppress(OSError):
                self.f.close()
        self.f = None
        discard(self.tmp)

    def close(self) -> None:
        if self.f is None:
            return
        try:
            self.f.close()
            self.f = None
            commit(self.tmp, self.path)
        except OSError as e:
            self._drop(e)
