"""Reading a recording back (`rerun.chunk.RrdReader`): per entity, the logged values by tick.

Used by the tests to check a recording against the run's trace, and handy in notebooks::

    rec = Recording.read("runs/campus.rrd")
    rec.scalars("detector/score")          # {tick: value}
    rec.column("events", "TextLog:text")   # {tick: [texts]}
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rerun.chunk as rrc


@dataclass
class Recording:
    """Every temporal row of a recording, grouped by entity: ``rows[entity]`` is a list of (tick, {column: value})."""

    rows: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=lambda: defaultdict(list))
    static: dict[str, dict[str, Any]] = field(default_factory=lambda: defaultdict(dict))

    @staticmethod
    def read(path: str | Path) -> "Recording":
        out = Recording()
        for chunk in rrc.RrdReader(str(path)).stream():
            batch = chunk.to_record_batch()
            entity = chunk.entity_path.lstrip("/")
            names = [n for n in batch.schema.names if ":" in n]
            if chunk.is_static or "tick" not in batch.schema.names:
                for n in names:
                    out.static[entity][n] = batch.column(n)[0].as_py()
                continue
            ticks = batch.column("tick").to_pylist()
            cols = {n: batch.column(n).to_pylist() for n in names}
            for i, t in enumerate(ticks):
                out.rows[entity].append((int(t), {n: cols[n][i] for n in names if cols[n][i] is not None}))
        for entity in out.rows:
            out.rows[entity].sort(key=lambda r: r[0])
        return out

    def column(self, entity: str, name: str) -> dict[int, Any]:
        """``{tick: value}`` of one column (the last value logged at each tick)."""
        return {t: row[name] for t, row in self.rows.get(entity, []) if name in row}

    def values(self, entity: str, name: str) -> list[tuple[int, Any]]:
        """Every value of one column in tick order (several per tick where several were logged)."""
        return [(t, row[name]) for t, row in self.rows.get(entity, []) if name in row]

    def scalars(self, entity: str) -> dict[int, float]:
        return {t: v[0] for t, v in self.column(entity, "Scalars:scalars").items()}

    def entities(self) -> list[str]:
        return sorted(set(self.rows) | set(self.static))
