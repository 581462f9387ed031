"""Schemas for what a mission asks of the simulator: the world to build and the failures to inject.

These are pydantic models so a mission file is validated field by field (unknown keys are errors) and so
`infer-bt schema` can emit JSON Schema for editors.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from ..specfile import SpecModel
from .style import STYLES

SegmentKind = Literal["corridor", "plaza", "park"]
FailureType = Literal["sensor_failure", "dead_end", "local_minimum", "dynamic_obstacle", "infeasible_goal"]
Side = Literal["left", "right"]


MAX_WORLD_M = 20_000.0  # a whole route; longer ones take minutes to build and draw
MIN_PLACED_M = 2.0  # geometry a failure places is at least this far ahead of the robot: room to see it and stop


class SegmentSpec(SpecModel):
    """One stretch of the route."""

    kind: SegmentKind = Field(description="corridor (indoor), plaza (wide, cluttered), park (grass, winding path)")
    length_m: float = Field(gt=2.0, le=5000.0, description="length along the route centreline")
    turns: int | None = Field(
        default=None, ge=0, le=20, description="corridor only: number of 90-degree corners (default: seeded)"
    )
    pedestrians_per_100m: float = Field(
        default=6.0, ge=0.0, le=40.0, description="nominal pedestrian encounters (crossing, ahead, oncoming)"
    )
    clutter_per_10m: float = Field(default=2.0, ge=0.0, le=10.0, description="static clutter off the path")


class WorldSpec(SpecModel):
    """A procedurally built world: an ordered list of segments in one visual style."""

    style: str = Field(default="campus", description=f"one of: {', '.join(STYLES)}")
    segments: list[SegmentSpec] = Field(min_length=1, max_length=100)

    @field_validator("segments")
    @classmethod
    def _not_too_long(cls, v: list[SegmentSpec]) -> list[SegmentSpec]:
        total = sum(s.length_m for s in v)
        if total > MAX_WORLD_M:
            raise ValueError(f"the segments add up to {total:g} m; a world is at most {MAX_WORLD_M:g} m long")
        return v

    @field_validator("style")
    @classmethod
    def _known_style(cls, v: str) -> str:
        if v not in STYLES:
            raise ValueError(f"unknown style {v!r}; known: {', '.join(STYLES)}")
        return v

    @property
    def length_m(self) -> float:
        return sum(s.length_m for s in self.segments)


class FailureSpec(SpecModel):
    """One injected failure, triggered by route distance (``at_m``) or by time (``t_s``).

    For ``dead_end`` and ``local_minimum`` the trigger places geometry: with ``at_m`` it stands at that route
    distance from the start; with ``t_s`` it appears ``ahead_m`` in front of the robot at that time.
    """

    type: FailureType
    at_m: float | None = Field(default=None, ge=0.0, le=MAX_WORLD_M, description="trigger at this route distance")
    t_s: float | None = Field(default=None, ge=0.0, le=360_000.0, description="trigger at this time")
    side: Side | None = Field(
        default=None, description="dynamic_obstacle: side the pedestrian steps in from; local_minimum: side the clutter sits on"
    )
    distance_m: float | None = Field(
        default=None, ge=0.45, le=3.0, description="dynamic_obstacle: distance to the robot (default seeded in 0.5-1.5)"
    )
    bearing_deg: float | None = Field(
        default=None, ge=0.0, le=65.0, description="dynamic_obstacle: bearing off the heading (default seeded 30-60, inside the side "
                                                 "camera)"
    )
    linger_s: float = Field(default=3.0, ge=0.0, le=60.0, description="dynamic_obstacle: time it stands before leaving")
    reaction_s: float = Field(
        default=0.0, ge=0.0, le=5.0,
        description="dynamic_obstacle: a drawn placement that the robot, driving straight on at its speed, would touch "
                    "sooner than this is drawn again (the pedestrian steps in near the robot, not onto it; 0: any)")
    ahead_m: float = Field(default=2.5, ge=MIN_PLACED_M, le=20.0,
                           description="dead_end/local_minimum with t_s: placement ahead (at least as far as a placed "
                                       "failure's at_m must be from the start: room to see it and stop)")
    cameras: list[int] = Field(default=[0, 1, 2], min_length=1, max_length=3,
                               description="sensor_failure: which cameras go black (0=left)")
    goal: Literal["passed", "beyond_wall"] = Field(
        default="passed", description="infeasible_goal: where its goal view is taken: passed (a stretch of the route "
        "the robot has driven, facing along it: the same world, not on the leg ahead) or beyond_wall (outside the "
        "world, beyond the wall on the failure's side: the easy variant)")

    @model_validator(mode="after")
    def _one_trigger(self) -> "FailureSpec":
        if (self.at_m is None) == (self.t_s is None):
            raise ValueError("give exactly one of at_m or t_s")
        if any(c not in (0, 1, 2) for c in self.cameras):
            raise ValueError("cameras must be among 0 (left), 1 (middle), 2 (right)")
        if "goal" in self.model_fields_set and self.type != "infeasible_goal":
            raise ValueError("goal: only an infeasible_goal has a goal view to place")
        return self
