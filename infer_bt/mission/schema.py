"""The mission file schema (``missions/*.yaml``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Optional

from pydantic import (
    Field,
    PrivateAttr,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)

from ..shipped import MISSION_SUFFIXES, resolve
from ..sim.realism import RealismSpec
from ..sim.spec import MAX_WORLD_M, MIN_PLACED_M, FailureSpec, WorldSpec
from ..specfile import Setting, SpecError, SpecModel, read_yaml, validate
from ..tree_parameters import section as tunables_of
from ..tree_parameters import tunable

MAX_LEG_S = 36_000.0  # ten hours of simulated time per leg: a run always ends
PLACED = ("dead_end", "local_minimum")  # failures that put geometry on the route


class LegSpec(SpecModel):
    """One leg of the route, ending at a route distance (``end_m``) or at a waypoint on the route (``waypoint``)."""

    name: str = Field(min_length=1, max_length=100)
    end_m: float | None = Field(default=None, gt=0.0, description="route distance (from the start) where the leg ends")
    waypoint: tuple[float, float] | None = Field(default=None, description="[x, y] where the leg ends (projected on the route)")
    time_budget_s: float = Field(gt=0.0, le=MAX_LEG_S, description="the leg times out after this long (simulated s)")
    goal_every_m: float | None = Field(default=None, ge=0.5, le=20.0,
                                       description="a goal-conditioned policy's route: goal views on the centreline "
                                                   "every this many metres (default: the spacing the policy was "
                                                   "trained with)")

    @model_validator(mode="after")
    def _one_end(self) -> "LegSpec":
        if (self.end_m is None) == (self.waypoint is None):
            raise ValueError("give exactly one of end_m or waypoint")
        if self.waypoint is not None and max(map(abs, self.waypoint)) > MAX_WORLD_M:
            raise ValueError(f"waypoint {list(self.waypoint)} is farther than {MAX_WORLD_M:g} m from the start: outside "
                             "any world")
        return self


class DetectionSpec(SpecModel):
    """How the executive reads the detector (the band itself is calibrated with the policy)."""

    alpha: float | None = Field(default=None, gt=0.0, lt=1.0,
                                description="the band's miscoverage; must match the policy's calibration (default: as calibrated)")
    chunk: int | None = Field(default=None, ge=1, le=100_000,
                              description="the band's T; must match the calibration (default: as calibrated)")
    n_consecutive: Annotated[int, tunable("n_consecutive")] | None = tunable("n_consecutive").field()
    goal_check: Literal["reason", "detect"] | None = Field(
        default=None,
        description="a goal-conditioned policy's goal check (its distance head against the calibrated bound): "
                    "reason (default) names why a recovery failed and turns it into a look-about, but only the "
                    "detector's score detects; detect: a goal read beyond the bound makes the tick OOD by itself")


_RECOVERY_FIELDS: dict[str, Any] = {p.name: (Optional[p.annotated], p.field()) for p in tunables_of("recovery")}
_Recovery: Any = create_model("_Recovery", __base__=SpecModel, __module__=__name__, **_RECOVERY_FIELDS)


class RecoverySpec(_Recovery):
    """Overrides of the tree's parameters; a key left out keeps the tree's value (`infer-bt params`). Its fields are
    generated from `tree_parameters.PARAMETERS`: one declaration per parameter."""


class Ros2Spec(SpecModel):
    """A ROS 2 robot's topics and settings (``robot: ros2``); every field has ROS 2's usual default."""

    cameras: tuple[str, ...] = Field(
        default=("/camera/left/image_raw", "/camera/middle/image_raw", "/camera/right/image_raw"),
        description="the camera topics, left to right: three, or one for a one-camera policy (sensor_msgs/msg/Image, "
                    "or CompressedImage)")
    compressed: bool = Field(default=False, description="the cameras publish sensor_msgs/msg/CompressedImage")
    odom: str = Field(default="/odom", min_length=1, max_length=200, description="nav_msgs/msg/Odometry")
    scan: str | None = Field(default=None, min_length=1, max_length=200,
                             description="an optional sensor_msgs/msg/LaserScan for the guard")
    cmd_vel: str = Field(default="/cmd_vel", min_length=1, max_length=200, description="geometry_msgs/msg/Twist out")
    help: str = Field(default="/infer/help", min_length=1, max_length=200, description="the help request out")
    status: str = Field(default="/infer/status", min_length=1, max_length=200, description="the tree's status out")
    image_size: tuple[int, int] | None = Field(default=None, description="[H, W] each camera image is resized to "
                                                                         "(default: the policy's)")
    stale_s: float = Field(default=0.3, gt=0.0, le=10.0,
                           description="a camera or the odometry silent this long stops the robot and asks for help")
    domain_id: int | None = Field(default=None, ge=0, le=232, description="ROS_DOMAIN_ID (default: the environment's)")

    @field_validator("cameras")
    @classmethod
    def _topics(cls, cams: tuple[str, ...]) -> tuple[str, ...]:
        if len(cams) not in (1, 3):
            raise ValueError(f"{len(cams)} camera topics: three (left, middle, right) or one")
        if any(not c or len(c) > 200 for c in cams):
            raise ValueError("each camera topic is a name of 1 to 200 characters")
        return cams


class MissionSpec(SpecModel):
    """A mission: a world, a route split into legs, and failures to inject."""

    name: str = Field(min_length=1, max_length=100)
    seed: int = Field(default=0, ge=0, le=2**32 - 1, description="fixes the world, the pedestrians and every seeded draw")
    world: WorldSpec
    legs: list[LegSpec] = Field(min_length=1, max_length=100)
    failures: list[FailureSpec] = Field(default_factory=list, max_length=100)
    tree: str = Field(default="infer", description="behaviour tree to run (trees/NAME.yaml)")
    policy: str = Field(default="default", description="OOD-aware policy to load")
    route: str | None = Field(default=None, min_length=1, max_length=4096,
                              description="a route file (YAML waypoints or CSV, in the robot's odometry frame; relative "
                                          "to the mission file) the legs follow instead of the world's centreline")
    detector: str | None = Field(default=None, min_length=1, max_length=100,
                                    description="which of the policy's calibrated detectors drives the tree (proximity, "
                                    "vib_kl, patch, mahalanobis, …; default: the model folder's own)")
    detection: DetectionSpec = Field(default_factory=DetectionSpec)
    recovery: RecoverySpec = Field(default_factory=RecoverySpec)
    robot: Literal["sim", "ros2"] = Field(default="sim", description="the robot the mission drives: sim (the built-in "
                                          "simulator) or ros2 (a ROS 2 robot over DDS; --robot overrides)")
    ros2: Ros2Spec = Field(default_factory=Ros2Spec, description="the ROS 2 robot's topics and settings")
    realism: RealismSpec = Field(default_factory=RealismSpec,
                                 description="the simulated robot's flaws: preset ideal (the default) or realistic, "
                                             "and any part set apart from it (docs/realism.md)")
    route_frame: Literal["odometry", "aligned"] | None = Field(
        default=None, description="how the executive reads the route against the pose: odometry (the route is in "
                                  "the odometry frame, exactly) or aligned (it aligns the route to the odometry as it "
                                  "drives, through the localiser when the robot has one); default: odometry in the "
                                  "ideal world and on a ROS 2 robot, aligned under any other realism")
    odometry_tolerance: float = Field(default=0.02, ge=0.0, le=0.2,
                                      description="with an aligned route: the odometry's scale error at worst, as a "
                                                  "share of the distance driven; a leg may end as far before its goal "
                                                  "as the distance along the route is uncertain by it")
    _source: tuple[str, dict] = PrivateAttr(default=("", {}))  # file and key-path -> line, for errors found later

    def error(self, field: tuple, message: str) -> SpecError:
        """A `SpecError` at ``field`` of the file this mission came from (for checks that need the built world)."""
        path, lines = self._source
        line = next((lines[field[:n]] for n in range(len(field), -1, -1) if field[:n] in lines), None)
        return SpecError(path or self.name, line, ".".join(map(str, field)), message)

    def aligned(self) -> bool:
        """Does the executive align the route to the odometry (`route_frame`, or its default)?"""
        if self.route_frame is not None:
            return self.route_frame == "aligned"
        return self.robot == "sim" and not self.realism.ideal

    def route_path(self) -> Path | None:
        """The route file, resolved against the mission file's folder (None: the world's own route)."""
        if self.route is None:
            return None
        p = Path(self.route)
        return p if p.is_absolute() or not self._source[0] else Path(self._source[0]).parent / p

    def tree_parameters(self) -> dict[str, Setting]:
        """What this mission sets of its tree's ``parameters:`` (detection.n_consecutive and the recovery section),
        each with the file and line it was set at; everything else keeps the tree's default."""
        path, lines = self._source
        out: dict[str, Setting] = {}
        for section, spec in (("detection", self.detection), ("recovery", self.recovery)):
            for k in spec.model_fields_set:
                v = getattr(spec, k)
                if v is None or (section == "detection" and k != "n_consecutive"):
                    continue
                at = (section, k)
                line = next((lines[at[:n]] for n in range(2, -1, -1) if at[:n] in lines), None)
                out[k] = Setting(v, path or self.name, line, f"{section}.{k}", "mission")
        return out

    @field_validator("failures")
    @classmethod
    def _failures_on_route(cls, failures: list[FailureSpec], info: ValidationInfo) -> list[FailureSpec]:
        world = info.data.get("world")
        for i, f in enumerate(failures):
            if f.at_m is not None and world is not None and f.at_m > world.length_m:
                raise ValueError(f"failure {i} is at {f.at_m} m but the world is only {world.length_m} m long")
            if f.at_m is not None and f.type in PLACED and f.at_m < MIN_PLACED_M:
                raise ValueError(f"failure {i}: a {f.type} is placed on the route; at_m must be at least {MIN_PLACED_M} m, "
                                 "clear of the start pose")
        return failures

    @field_validator("legs")
    @classmethod
    def _legs_fit(cls, legs: list[LegSpec], info: ValidationInfo) -> list[LegSpec]:
        prev = 0.0
        for i, leg in enumerate(legs):
            if leg.end_m is None:
                continue  # a waypoint: checked against the built route when the run starts
            if leg.end_m <= prev:
                raise ValueError(f"legs must end in increasing order (leg {i} ends at {leg.end_m} m)")
            prev = leg.end_m
        world = info.data.get("world")
        if world is not None and prev > world.length_m + 1e-6:
            raise ValueError(f"the last leg ends at {prev} m but the world is only {world.length_m} m long")
        return legs


BUILTIN_WORLDS = {
    "corridor": [{"kind": "corridor", "length_m": 40}],
    "plaza": [{"kind": "plaza", "length_m": 40}],
    "park": [{"kind": "park", "length_m": 40}],
    "campus": [{"kind": "corridor", "length_m": 60}, {"kind": "plaza", "length_m": 90}, {"kind": "park", "length_m": 150}],
}


def load_mission(path: str | Path) -> MissionSpec:
    """Load a mission file (or a built-in mission by name), or a world-only file (``world:`` and optional
    ``failures:``) as a one-leg mission."""
    path = resolve(path, "mission", MISSION_SUFFIXES) or Path(path)
    data, lines = read_yaml(path)
    if isinstance(data, dict) and "world" in data and "legs" not in data and "name" not in data:
        world = validate(WorldSpec, data.get("world"), path, {k[1:]: v for k, v in lines.items() if k[:1] == ("world",)})
        data = {"name": Path(path).stem, "legs": [{"name": "route", "end_m": world.length_m, "time_budget_s": world.length_m * 4}], **data}
    if not isinstance(data, dict):
        raise SpecError(path, 1, None, "a mission file must be a mapping")
    mission = validate(MissionSpec, data, path, lines)
    mission._source = (str(path), lines)
    return mission


def builtin_mission(name: str, style: str = "campus") -> MissionSpec:
    """A one-leg mission through a built-in world (``corridor``, ``plaza``, ``park``, ``campus``)."""
    world = WorldSpec.model_validate({"style": style, "segments": BUILTIN_WORLDS[name]})
    length = world.length_m
    return MissionSpec(name=name, world=world, legs=[LegSpec(name=name, end_m=length, time_budget_s=length * 4)])
