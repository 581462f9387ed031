"""How far the simulated world falls short of a robot's: the mission's ``realism:`` section and its two presets.

``ideal`` is the simulator's own world: true pose as odometry, perfect cameras, commands that act at once, the
centreline as the route, and pedestrians that appear in place and always leave. ``realistic`` gives a robot's flaws,
each with the source of its value (below). A mission names a preset and may set any field of any part; a part or field
it leaves out takes the preset's value::

    realism:
      preset: realistic
      odometry: {scale_error: 0.03}

Sources of the ``realistic`` values:

* camera: read noise 2 levels and shot noise 0.05 levels²/level, about a small-pixel CMOS sensor's (full well of some
  5,000 e⁻ over 8 bits: 20 e⁻ a level); auto-exposure wander of 5 % with a 5 s time constant; 10 ms exposure
  (indoor lighting); one period of latency (a USB camera and its driver take 50-100 ms); 2 % of frames dropped.
* odometry: wheel odometry fused with a MEMS gyro. Distance scale error up to 2 % (wheel odometry drifts by 1-3 % of
  distance travelled, Borenstein & Feng's UMBmark); heading bias up to 0.05 °/m (a gyro's residual bias of some
  10 °/h at about 1 m/s); random walk 1 cm/√m and 0.1 °/√m.
* actuation: a base's velocity loop as a first-order lag of 0.2 s, one period of dead time.
* route: the route a planner hands the robot, waypoints every 5 m, off the true path by up to a map's error
  (σ 0.25 m, smooth).
* localisation: none (a robot with a map-based localiser sets ``localisation: {enabled: true}``: errors of AMCL on
  a good map, σ 0.15 m and 2°, with a jump of 1 m about once every five minutes that lasts 2 s).
* pedestrians: the close one walks in at 1.3 m/s (a typical walking speed) from out of view, stands for a time drawn
  around the failure's ``linger_s`` (log-normal, σ 0.5), and one in five stays until the robot has gone round; one
  nominal walker ahead in five stops in the path for 3-8 s.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from ..specfile import SpecModel


class CameraModel(SpecModel):
    """The cameras' flaws, each seeded per run and per camera."""

    read_noise: float = Field(default=0.0, ge=0.0, le=50.0, description="σ of the read noise, in 8-bit levels")
    shot_noise: float = Field(default=0.0, ge=0.0, le=5.0,
                              description="shot noise: its variance in levels² per level of signal")
    gain_drift: float = Field(default=0.0, ge=0.0, le=0.5,
                              description="σ of the auto-exposure's gain wander (relative, around 1)")
    gain_tau_s: float = Field(default=5.0, gt=0.0, le=600.0, description="time constant of the gain wander")
    exposure_s: float = Field(default=0.0, ge=0.0, le=0.05,
                              description="exposure time: motion blur spans the image motion during it")
    latency_periods: int = Field(default=0, ge=0, le=2, description="frames arrive this many control periods late")
    drop_rate: float = Field(default=0.0, ge=0.0, le=0.5,
                             description="chance that a camera's frame is dropped (the one before it is seen again)")


class OdometryModel(SpecModel):
    """Odometry's drift: what the robot reports as its pose is integrated from the true motion with these errors."""

    scale_error: float = Field(default=0.0, ge=0.0, le=0.1,
                               description="distance scale error: each run draws one in ± this (0.02: 2 %)")
    yaw_bias_deg_per_m: float = Field(default=0.0, ge=0.0, le=2.0,
                                      description="heading bias per metre driven: each run draws one in ± this")
    noise_m_per_sqrt_m: float = Field(default=0.0, ge=0.0, le=0.2,
                                      description="random walk of the distance, m per √m driven")
    yaw_noise_deg_per_sqrt_m: float = Field(default=0.0, ge=0.0, le=5.0,
                                            description="random walk of the heading, ° per √m driven")


class LocalisationModel(SpecModel):
    """An optional map-based localiser: a pose in the route's frame with bounded error and occasional jumps."""

    enabled: bool = Field(default=False, description="the robot has a localiser (the executive then uses it)")
    error_m: float = Field(default=0.15, ge=0.0, le=5.0, description="σ of its position error (slow, bounded at 3σ)")
    yaw_error_deg: float = Field(default=2.0, ge=0.0, le=30.0, description="σ of its heading error")
    jumps_per_min: float = Field(default=0.2, ge=0.0, le=60.0, description="how often it jumps to a wrong pose")
    jump_m: float = Field(default=1.0, ge=0.0, le=20.0, description="how far a jump puts it off")
    jump_s: float = Field(default=2.0, ge=0.1, le=60.0, description="how long a jump lasts before it recovers")


class ActuationModel(SpecModel):
    """The base's response to a velocity command."""

    lag_s: float = Field(default=0.0, ge=0.0, le=2.0, description="first-order time constant of the velocity loop")
    dead_periods: int = Field(default=0, ge=0, le=3, description="control periods before a command starts to act")


class RouteKnowledge(SpecModel):
    """The route the executive is given, against the true path."""

    every_m: float = Field(default=0.0, ge=0.0, le=50.0,
                           description="waypoint spacing (0: the world's centreline every 0.5 m, exact)")
    offset_m: float = Field(default=0.0, ge=0.0, le=3.0, description="σ of the route's smooth offset from the true path")
    offset_span_m: float = Field(default=20.0, gt=0.0, le=500.0, description="how far along the offset keeps its sign")


class PedestrianModel(SpecModel):
    """How pedestrians behave beyond the scripted minimum."""

    approach: bool = Field(default=False, description="the close pedestrian walks in from out of view (else it "
                                                      "appears in place)")
    approach_speed_m_s: float = Field(default=1.3, gt=0.2, le=3.0, description="its walking speed")
    linger_spread: float = Field(default=0.0, ge=0.0, le=2.0,
                                 description="σ of log linger time around the failure's linger_s (0: exactly it)")
    stay_p: float = Field(default=0.0, ge=0.0, le=1.0,
                          description="chance that it stays until the robot has gone round it")
    nominal_stop_p: float = Field(default=0.0, ge=0.0, le=1.0,
                                  description="chance that a nominal walker ahead stops in the path")
    nominal_stop_s: tuple[float, float] = Field(default=(3.0, 8.0), description="how long such a stop lasts (range)")


PARTS = {"camera": CameraModel, "odometry": OdometryModel, "localisation": LocalisationModel,
         "actuation": ActuationModel, "route": RouteKnowledge, "pedestrians": PedestrianModel}

PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "ideal": {k: {} for k in PARTS},
    "realistic": {
        "camera": {"read_noise": 2.0, "shot_noise": 0.05, "gain_drift": 0.05, "gain_tau_s": 5.0, "exposure_s": 0.01,
                   "latency_periods": 1, "drop_rate": 0.02},
        "odometry": {"scale_error": 0.02, "yaw_bias_deg_per_m": 0.05, "noise_m_per_sqrt_m": 0.01,
                     "yaw_noise_deg_per_sqrt_m": 0.1},
        "localisation": {},
        "actuation": {"lag_s": 0.2, "dead_periods": 1},
        "route": {"every_m": 5.0, "offset_m": 0.25},
        "pedestrians": {"approach": True, "linger_spread": 0.5, "stay_p": 0.2, "nominal_stop_p": 0.2},
    },
}
Preset = Literal["ideal", "realistic"]


class RealismSpec(SpecModel):
    """The mission's ``realism:``: a preset, and any part or field set apart from it."""

    preset: Preset = Field(default="ideal", description="ideal (the simulator's own world) or realistic (a robot's "
                                                        "flaws, with sourced values)")
    camera: CameraModel = Field(default_factory=CameraModel, description="noise, gain, blur, latency, dropped frames")
    odometry: OdometryModel = Field(default_factory=OdometryModel, description="drift of the reported pose")
    localisation: LocalisationModel = Field(default_factory=LocalisationModel, description="a map-based localiser")
    actuation: ActuationModel = Field(default_factory=ActuationModel, description="the base's lag")
    route: RouteKnowledge = Field(default_factory=RouteKnowledge, description="the route the executive is given")
    pedestrians: PedestrianModel = Field(default_factory=PedestrianModel, description="approach, linger, stops")

    @model_validator(mode="before")
    @classmethod
    def _from_preset(cls, data: Any) -> Any:
        """Each part's fields: the preset's, with what the mission sets over them."""
        if not isinstance(data, dict):
            return data
        preset = data.get("preset", "ideal")
        if preset not in PRESETS:
            return data  # the field's own check names the choices
        out = dict(data)
        for part, values in PRESETS[preset].items():
            given = data.get(part)
            if given is None or isinstance(given, dict):
                out[part] = {**values, **(given or {})}
        return out

    @property
    def ideal(self) -> bool:
        """No flaw at all: the run is the simulator's own, bit for bit."""
        return all(getattr(self, part) == model() for part, model in PARTS.items())


def realism(preset: str = "ideal", **parts: dict) -> RealismSpec:
    """A `RealismSpec` from a preset name and parts set over it (``realism("realistic", odometry={...})``)."""
    return RealismSpec.model_validate({"preset": preset, **parts})
