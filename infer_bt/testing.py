"""Test doubles for exercising recovery logic without a simulator or a trained model.

* `parse_script` turns a compact detection script — ``"ok*20, ood:R*3, ok*5"`` — into per-tick detections.
* `ScriptedPolicy` has the `OODAwarePolicy` interface (``step``, ``reset``) and returns those detections as
  `Perception` objects (with a matching heatmap, bin scores and side).
* `RecordingRobot` implements `Robot`, integrates the commands it is sent, and records every command, stop and help
  request for assertions.

Script items (comma separated, each optionally ``*N``): ``ok`` (in distribution); ``ood`` (detected, nothing localised:
a flat map, as for a blackout); ``ood:L``, ``ood:M``, ``ood:R`` or combinations such as ``ood:LR`` (detected, those bins
OOD). After the script ends the policy keeps answering ``ok``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from .ood.bins import side_of
from .ood.policy import Perception
from .robot import CONTROL_DT, Observation
from .sim.kinematics import Limits, integrate

_ITEM = re.compile(r"^(ok|ood)(?::([LMR]{1,3}))?(?:\*(\d+))?$")


@dataclass(frozen=True)
class ScriptedTick:
    ood: bool
    bins: tuple[bool, bool, bool] = (False, False, False)


def parse_script(script: str) -> list[ScriptedTick]:
    """Parse a detection script; raises ValueError naming the bad item and its position."""
    ticks: list[ScriptedTick] = []
    for i, raw in enumerate(script.split(","), start=1):
        item = raw.strip()
        m = _ITEM.match(item)
        if not m:
            raise ValueError(f"script item {i} {item!r}: expected ok, ood or ood:[LMR], optionally *N")
        kind, sides, count = m.group(1), m.group(2) or "", int(m.group(3) or 1)
        if kind == "ok" and sides:
            raise ValueError(f"script item {i} {item!r}: only ood takes bins")
        if len(set(sides)) != len(sides):
            raise ValueError(f"script item {i} {item!r}: a bin is repeated")
        bins = ("L" in sides, "M" in sides, "R" in sides)
        ticks += [ScriptedTick(kind == "ood", bins)] * count
    return ticks


class ScriptedPolicy:
    """Plays a detection script tick by tick through the `OODAwarePolicy` interface.

    Args:
        script: a detection script (see the module docstring) or parsed ticks.
        action: the (v, ω) the 'policy' proposes on every tick.
        bound: the band bound reported; scores are 2× it when OOD and 0.5× otherwise.
        image_hw: per-camera image size of the synthetic heatmap.
    """

    def __init__(self, script: str | list[ScriptedTick], action: tuple[float, float] = (0.5, 0.0), bound: float = 10.0,
                 image_hw: tuple[int, int] = (48, 64)):
        self.ticks = parse_script(script) if isinstance(script, str) else list(script)
        self.action = action
        self.bound = bound
        self.image_hw = image_hw
        self.i = 0
        self.t = 0
        self.resets = 0

    def reset(self) -> None:
        self.t = 0
        self.resets += 1

    def step(self, obs: Observation) -> Perception:
        tick = self.ticks[self.i] if self.i < len(self.ticks) else ScriptedTick(False)
        self.i += 1
        h, w = self.image_hw
        heat = np.full((h, 3 * w), 0.1, np.float32)
        for b, hot in enumerate(tick.bins):
            if hot:
                heat[:, b * w : (b + 1) * w] = 1.0
        bin_ood = np.array(tick.bins)
        side = side_of(tick.bins)
        score = self.bound * (2.0 if tick.ood else 0.5)
        t = self.t
        self.t += 1
        return Perception(self.action, score, score, self.bound, tick.ood, heat, np.where(bin_ood, 2.0, 0.5), bin_ood, side, t)


@dataclass
class RecordingRobot:
    """A `Robot` that integrates its commands (within `Limits`) and records everything it is asked to do."""

    limits: Limits = field(default_factory=Limits)
    image_hw: tuple[int, int] = (48, 64)
    pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t: float = 0.0
    commands: list[tuple[float, float]] = field(default_factory=list)
    stops: int = 0
    help_reasons: list[str] = field(default_factory=list)

    def observe(self) -> Observation:
        h, w = self.image_hw
        return Observation(images=np.zeros((3, h, w, 3), np.uint8), pose=self.pose.copy(), t=self.t)

    def command(self, v: float, omega: float) -> None:
        v, omega = self.limits.clamp(v, omega)
        self.commands.append((v, omega))
        self.pose = integrate(self.pose, v, omega, CONTROL_DT)
        self.t = round(self.t + CONTROL_DT, 6)

    def stop(self) -> None:
        self.stops += 1
        self.t = round(self.t + CONTROL_DT, 6)

    def request_help(self, reason: str) -> None:
        self.help_reasons.append(reason)
        self.stop()
