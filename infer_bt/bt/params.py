"""Typed, range-checked node parameters.

A project behaviour's constructor annotates each parameter with one of these types. The tree loader validates every
value a tree file or a mission gives against that annotation (pydantic, finite numbers only) before anything is
built, so a bad value is one ``file:line`` error and never a node that hangs or crashes. The ranges are the ones the
behaviours are written for: a speed too small to arrive, or a turn rate above the platform's, is refused.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

Count = Annotated[int, Field(ge=1, le=1000)]
"""A number of ticks or attempts."""
Metres = Annotated[float, Field(ge=0.0, le=100.0)]
"""A distance; 0 switches the step off where the behaviour says so."""
PositiveMetres = Annotated[float, Field(gt=0.0, le=100.0)]
Seconds = Annotated[float, Field(gt=0.0, le=600.0)]
Speed = Annotated[float, Field(ge=0.05, le=2.0)]
"""m/s of a macro-action's own motion: slow enough to be safe, fast enough to arrive."""
CautionSpeed = Annotated[float, Field(ge=0.0, le=2.0)]
TurnRate = Annotated[float, Field(ge=0.05, le=3.0)]
"""rad/s."""
Degrees = Annotated[float, Field(gt=0.0, le=180.0)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
FilterWeight = Annotated[float, Field(ge=0.0, lt=1.0)]
"""An exponential filter's weight of the past per update; 0 switches the filter off."""
Bearing = Annotated[float, Field(ge=0.0, le=180.0)]
"""Degrees off the robot's heading, to a side the node names."""
Attempts = Annotated[int, Field(ge=-1, le=1_000_000)]
"""A count of BT.CPP's retries or cycles; -1: without end (0 is refused by the node)."""
Milliseconds = Annotated[int, Field(ge=0, le=3_600_000)]
"""BT.CPP's durations, in ms of the robot's time."""
