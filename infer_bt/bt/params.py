"""Typed, range-checked node parameters that no tunable feeds.

A parameter a tunable feeds is annotated with its declaration (`tree_parameters.tunable`); the ones here are a
node's own (a count of attempts a condition compares with, a bearing, BT.CPP's durations). The tree loader
validates every value a tree file gives against the annotation (pydantic, finite numbers only) before anything is
built, so a bad value is one ``file:line`` error and never a node that hangs or crashes.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

Count = Annotated[int, Field(ge=1, le=1000)]
"""A number of ticks or attempts."""
PositiveMetres = Annotated[float, Field(gt=0.0, le=100.0)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
Bearing = Annotated[float, Field(ge=0.0, le=180.0)]
"""Degrees off the robot's heading, to a side the node names."""
Attempts = Annotated[int, Field(ge=-1, le=1_000_000)]
"""A count of BT.CPP's retries or cycles; -1: without end (0 is refused by the node)."""
Milliseconds = Annotated[int, Field(ge=0, le=3_600_000)]
"""BT.CPP's durations, in ms of the robot's time."""
