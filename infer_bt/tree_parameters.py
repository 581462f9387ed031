"""The trees' tunable parameters, each declared once: its type, default, range, unit and description.

Everything else is generated from `PARAMETERS`:

* a mission's ``recovery:`` section (`mission.schema.RecoverySpec`) and ``detection.n_consecutive``, and so
  ``eval --set KEY=VALUE``;
* the ranges of the node parameters they feed (a node's constructor annotates
  ``distance_m: Annotated[float, tunable("backtrack_m")]``), so a tree file, a mission and an XML node are checked
  against one range;
* the default of a node parameter a tree leaves out (in YAML or BT.CPP XML): the tree's value of that tunable when
  the tree exposes it, else the default declared here;
* the ``parameters:`` a tree exposes by name (`bt.loader`), and `infer-bt nodes` / ``docs/nodes.md``.

No torch, no numpy: the mission schema and the tree loader read this without the model's stack.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Iterator, Literal

import annotated_types
from pydantic import Field


@dataclass(frozen=True)
class TreeParameter:
    """One tunable.

    Attributes:
        name: what trees write as ``$name`` and missions as a key of ``recovery:`` (or ``detection:``).
        type: ``int``, ``float`` or ``bool``.
        default: the value a tree that exposes the parameter without a value of its own runs with.
        ge, gt, le, lt: the range (None: no bound that side).
        unit: what the number counts (``m``, ``m/s``, ``rad/s``, ``deg``, ``s``, ``ticks``, ``attempts``; ``""``).
        description: one line, for the schema, ``--help`` and docs/nodes.md.
        section: the mission section that sets it (``recovery`` or ``detection``).
    """

    name: str
    type: type
    default: Any
    description: str
    unit: str = ""
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    section: Literal["recovery", "detection"] = "recovery"

    @property
    def __is_annotated_types_grouped_metadata__(self) -> bool:  # pydantic unpacks it into its bounds (`__iter__`)
        return True

    def __iter__(self) -> Iterator[object]:
        """The range as annotated-types constraints, which pydantic checks wherever this declaration annotates a type."""
        for name, cls in (("ge", annotated_types.Ge), ("gt", annotated_types.Gt), ("le", annotated_types.Le),
                          ("lt", annotated_types.Lt)):
            if getattr(self, name) is not None:
                yield cls(getattr(self, name))

    @property
    def annotated(self) -> Any:
        """The range-checked type, ``Annotated[type, this declaration]``."""
        return Annotated[self.type, self]

    def range_text(self) -> str:
        """The range as a reader writes it: ``0 < x <= 20 m``."""
        if self.type is bool:
            return "true | false"
        lo = f"{self.ge:g} <= " if self.ge is not None else f"{self.gt:g} < " if self.gt is not None else ""
        hi = f" <= {self.le:g}" if self.le is not None else f" < {self.lt:g}" if self.lt is not None else ""
        return f"{lo}x{hi}" + (f" {self.unit}" if self.unit else "")

    def field(self) -> Any:
        """A mission schema field: optional (unset keeps the tree's value), described with unit and default."""
        unit = f" ({self.unit})" if self.unit else ""
        return Field(default=None, description=f"{self.description}{unit}; default {self.default!r}")


def _p(name: str, type_: type, default: Any, unit: str, description: str, **bounds: Any) -> TreeParameter:
    return TreeParameter(name, type_, default, description, unit, **bounds)


PARAMETERS: dict[str, TreeParameter] = {p.name: p for p in (
    _p("n_consecutive", int, 3, "ticks", "ticks above the band before detection", ge=1, le=50, section="detection"),
    _p("caution_v", float, 0.25, "m/s", "speed cap while a sudden onset is seen but detection is not yet confirmed",
       ge=0.0, le=1.0),
    _p("k_clear", int, 3, "ticks", "consecutive in-distribution ticks that end a recovery", ge=1, le=50),
    _p("recheck_s", float, 0.3, "s", "how long a re-check waits for them after a macro-action", gt=0.0, le=30.0),
    _p("t_max_tries", int, 3, "attempts", "recovery attempts before get_help", ge=1, le=20),
    _p("reset_after_m", float, 3.0, "m", "policy-driven progress after a recovery that resets the attempt count",
       ge=0.0, le=100.0),
    _p("rotate_deg", float, 45.0, "deg", "rotate_left/right: the turn", gt=0.0, le=180.0),
    _p("rotate_rate", float, 1.5, "rad/s", "rotate_left/right: the turn rate", ge=0.05, le=1.5),
    _p("advance_m", float, 1.2, "m", "rotate_left/right: straight advance after the turn", ge=0.0, le=5.0),
    _p("advance_speed", float, 0.8, "m/s", "rotate_left/right: speed of the advance and the pass", ge=0.05, le=1.0),
    _p("turn_back", bool, True, "", "rotate_left/right: turn back to the original heading after the advance "
       "(a sidestep)"),
    _p("pass_m", float, 2.0, "m", "rotate_left/right: straight pass along the original heading after turning back, "
       "past what it side-stepped", ge=0.0, le=10.0),
    _p("wait_s", float, 6.0, "s", "after a sudden onset beside the robot (a pedestrian stepping in): longest wait "
       "for it to clear", gt=0.0, le=60.0),
    _p("max_sidesteps", int, 1, "", "sidesteps per recovery episode; later attempts backtrack (undoing the "
       "sidestep first)", ge=1, le=20),
    _p("grace_m", float, 1.5, "m", "after a recovery, OOD only beside the robot does not re-trigger for this long",
       ge=0.0, le=20.0),
    _p("backtrack_m", float, 1.0, "m", "path length a backtrack retraces", gt=0.0, le=20.0),
    _p("backtrack_speed", float, 0.5, "m/s", "backtrack: reversing speed cap (the platform's reversing limit caps "
       "it too)", ge=0.05, le=2.0),
    _p("lean_margin", float, 0.02, "", "heatmap centroid offset (-1..1) that counts as leaning to a side",
       ge=0.0, le=1.0),
    _p("middle_lean_margin", float, 0.15, "", "the same inside the middle camera, for trouble ahead (a barrier "
       "right across the path sits centred, clutter with a gap leans)", ge=0.0, le=1.0),
    _p("goal_radius_m", float, 1.0, "m", "distance at which a leg's goal counts as reached", gt=0.0, le=20.0),
    _p("guard_clearance_m", float, 0.6, "m", "guard: a macro-action's motion stops when something in its way is "
       "perceived nearer than this; 0 switches the guard off", ge=0.0, le=5.0),
    _p("memory_radius_m", float, 4.0, "m", "memory: tries this near in the episode count as tried here; 0 switches "
       "the memory off", ge=0.0, le=20.0),
    _p("heat_filter", float, 0.0, "", "the heatmap filter's per-cell weight of the past per OOD tick; 0 switches "
       "it off", ge=0.0, lt=1.0),
    _p("creep_m", float, 1.5, "m", "after a turn to the other side: how far the policy creeps on under the guard",
       gt=0.0, le=10.0),
    _p("creep_speed", float, 0.4, "m/s", "speed cap of that creep", ge=0.05, le=1.0),
    _p("turn_clear_m", float, 0.6, "m", "that turn only where the heading it would face is perceived clear this "
       "far; else the creep goes on from the heading the robot has", gt=0.0, le=5.0),
    _p("backtrack_far_m", float, 2.0, "m", "path length of a second backtrack at the same place", gt=0.0, le=20.0),
    _p("further_deg", float, 25.0, "deg", "a second sidestep the same way, after the first one's pass ran into "
       "what it stepped away from: its turn", gt=0.0, le=90.0),
    _p("further_m", float, 0.8, "m", "... and its straight advance", ge=0.0, le=5.0),
    _p("route_ahead_m", float, 6.0, "m", "route: a sidestep toward where the leg's path bends within this far "
       "passes along the path; 0 switches it off", ge=0.0, le=30.0),
    _p("return_off_m", float, 0.0, "m", "route: while the pose lies farther than this from the leg's path, the "
       "policy's turn steers back toward the path ahead, until half as far; 0 switches it off", ge=0.0, le=10.0),
    _p("route_min_deg", float, 25.0, "deg", "... when the path there lies at least this far off the heading",
       ge=0.0, le=90.0),
    _p("look_deg", float, 45.0, "deg", "a goal out of reach (goal-conditioned policies): first turn left in place "
       "this far, and re-check", gt=0.0, le=180.0),
    _p("look_across_deg", float, 90.0, "deg", "... then turn right this far (across), and re-check; later attempts "
       "as usual", gt=0.0, le=180.0),
    _p("random_sides", bool, False, "", "blind sides: each detection's left and right are swapped or not by a "
       "seeded coin, so the side a recovery picks ignores where the heatmap puts the trouble (the matched blind "
       "tree); false: the heatmap's sides"),
)}


def tunable(name: str) -> TreeParameter:
    """The declaration of ``name``, for a node parameter it feeds: ``Annotated[float, tunable("rotate_deg")]`` gives
    the parameter its range and, when a tree leaves it out, its default (`bt.palette`)."""
    return PARAMETERS[name]


def declaration(tp: Any) -> TreeParameter | None:
    """The tunable a node parameter's type names (`tunable`), or None."""
    for meta in getattr(tp, "__metadata__", ()):
        if isinstance(meta, TreeParameter):
            return meta
    return None


def section(name: str) -> list[TreeParameter]:
    """The tunables a mission section (``recovery`` or ``detection``) sets, in declaration order."""
    return [p for p in PARAMETERS.values() if p.section == name]
