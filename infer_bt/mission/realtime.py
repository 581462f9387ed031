"""Running on a robot in real time: a rate keeper that holds the control period, and a watchdog on the sensors.

The simulator runs as fast as the machine allows; a robot runs at its control rate, 10 Hz. `RateKeeper` sleeps to
the next period and counts the ticks that overran it (the summary reports them). `SensorWatchdog` reads a robot's
`robot.SensorHealth` each tick: a sensor silent for longer than ``stale_s`` stops the robot and asks for help,
naming the sensor and its age (``camera /cam_left silent for 0.6 s``), since the executive would otherwise act on a
frozen view.
"""

from __future__ import annotations

import time
from typing import Callable

from ..robot import CONTROL_DT, SensorHealth

STALE_S = 0.5  # a sensor silent this long stops the run (five control periods)


class RateKeeper:
    """Hold one tick per ``period_s`` of wall time.

    Args:
        period_s: the control period.
        clock, sleep: the wall clock and the sleep (replaced in tests).
    """

    def __init__(self, period_s: float = CONTROL_DT, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.period_s, self.clock, self.sleep = period_s, clock, sleep
        self.next: float | None = None
        self.ticks = 0
        self.overruns = 0
        self.worst_s = 0.0  # the longest tick, overrun or not

    def wait(self) -> None:
        """Return at the start of the next period: at once for the first tick, after sleeping for the others. A tick
        that ran past its period counts as an overrun, and the schedule restarts from now (no burst to catch up)."""
        now = self.clock()
        if self.next is not None:
            self.worst_s = max(self.worst_s, now - (self.next - self.period_s))
            if now > self.next + 1e-4:
                self.overruns += 1
                self.next = now
            else:
                self.sleep(self.next - now)
        else:
            self.next = now
        self.ticks += 1
        self.next += self.period_s

    def summary(self) -> dict:
        """What the run summary says of the rate: ticks, overruns, the longest tick (ms)."""
        return {"period_s": self.period_s, "ticks": self.ticks, "overruns": self.overruns,
                "worst_tick_ms": round(1000 * self.worst_s, 1)}


class SensorWatchdog:
    """Stop a run whose robot reports a sensor silent for longer than ``stale_s``.

    Args:
        stale_s: the longest silence allowed.
    """

    def __init__(self, stale_s: float = STALE_S):
        self.stale_s = stale_s

    def check(self, robot) -> str | None:
        """The reason to stop (the stalest silent sensor and its age), or None when every sensor is fresh or the robot
        reports none."""
        if not isinstance(robot, SensorHealth):
            return None
        ages = robot.sensor_ages()
        stale = [(age, name) for name, age in ages.items() if age > self.stale_s]
        if not stale:
            return None
        age, name = max(stale)
        return f"{name} silent for {age:.1f} s"
