"""Control nodes py_trees lacks: a retry whose count survives until real progress, and a seeded random choice."""


import typing
from typing import Annotated

import py_trees
from py_trees.common import Status
from py_trees.ports import PortInformation, PortsMixin

from ..tree_parameters import tunable
from .services import Services


class RecoveryRetry(PortsMixin, py_trees.decorators.Decorator):
    """Retry a recovery attempt up to ``num_failures`` times; the count resets only after real progress.

    py_trees' ``Retry`` resets its count whenever it is re-entered. A recovery that "succeeds" (the detector clears)
    but leaves the robot to drive straight back into the same trouble would then retry for ever. Here the count
    carries over between entries and resets only once the robot has made ``reset_after_m`` of real progress past where
    the previous detection happened (``odometer_m`` is the position along the driven path: backtracking takes away
    from it, so re-driving backed-over ground does not count); re-entering before that counts the previous,
    short-lived success as a failed attempt.
    With ``reset_after_m: 0`` this is the paper's rule (reset whenever detection clears).

    Like ``Retry``, a failed attempt returns RUNNING and is retried on the next tick; the ``num_failures``-th
    returns FAILURE (→ the selector's next child, ``GetHelp``).

    Args:
        num_failures: attempts before giving up (the paper's t_max_tries).
        reset_after_m: progress past the episode's first detection that makes the next detection a fresh episode.
    """

    INPUT_PORTS = {"odometer_m": PortInformation(float, description="from FollowPolicy", default_value=0.0)}
    OUTPUT_PORTS = {
        "attempts": PortInformation(int, description="failed attempts in this episode", default_value=0),
        "episode_start_s": PortInformation(float, description="when this recovery episode began", default_value=-1.0),
    }
    DEFAULT_KEYS = {"odometer_m": "/odometer_m", "attempts": "/attempts", "episode_start_s": "/episode_start_s"}
    STATUSES = "RUNNING while attempting (and after a failed attempt); SUCCESS when an attempt succeeds; FAILURE on the last failure"

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, services: Services,
                 num_failures: Annotated[int, tunable("t_max_tries")],
                 reset_after_m: Annotated[float, tunable("reset_after_m")], **kwargs: typing.Any):
        super().__init__(name=name, child=child, **kwargs)
        self.services = services
        self.num_failures, self.reset_after_m = num_failures, reset_after_m
        self.failures = 0
        self.entered_at_odometer: float | None = None
        self.last_succeeded = False

    def _odometer(self) -> float:
        try:
            return float(self.get_input("odometer_m"))
        except py_trees.ports.NoDataAvailable:
            return 0.0

    def initialise(self) -> None:
        odometer = self._odometer()
        progress = None if self.entered_at_odometer is None else odometer - self.entered_at_odometer
        if progress is None or progress >= self.reset_after_m:
            self.entered_at_odometer = odometer
            self.failures = 0
            self._set_output("episode_start_s", float(self.services.now))
        elif self.last_succeeded:
            self.failures += 1
        self._set_output("attempts", self.failures)

    def tick(self) -> typing.Iterator[py_trees.behaviour.Behaviour]:
        if self.status != Status.RUNNING:
            self.initialise()
        if self.failures >= self.num_failures:
            self.feedback_message = f"gave up: {self.failures} attempts did not hold"
            self.stop(Status.FAILURE)
            yield self
            return
        yield from self.decorated.tick()
        new_status = self.update()
        if new_status != Status.RUNNING:
            self.stop(new_status)
        self.status = new_status
        yield self

    def update(self) -> Status:
        child = self.decorated.status
        if child == Status.FAILURE:
            self.failures += 1
            self._set_output("attempts", self.failures)
            if self.failures < self.num_failures:
                self.feedback_message = f"attempt {self.failures} of {self.num_failures} failed"
                return Status.RUNNING
            self.feedback_message = f"all {self.num_failures} attempts failed"
            return Status.FAILURE
        if child == Status.RUNNING:
            self.feedback_message = f"attempt {self.failures + 1} of {self.num_failures}"
            return Status.RUNNING
        self.feedback_message = f"attempt {self.failures + 1} succeeded"
        return Status.SUCCESS

    def terminate(self, new_status: Status) -> None:
        if new_status in (Status.SUCCESS, Status.FAILURE):
            self.last_succeeded = new_status == Status.SUCCESS


class RandomChoice(PortsMixin, py_trees.composites.Composite):
    """Tick one child chosen at random (seeded from the run) each time this node is entered.

    The paper's blind recovery: a uniformly random corrective action, ignoring the heatmap.
    """

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}
    STATUSES = "the chosen child's status"

    def __init__(self, name: str, services: Services, children: list[py_trees.behaviour.Behaviour] | None = None,
                 **kwargs: typing.Any):
        super().__init__(name=name, children=children, **kwargs)
        self.services = services

    def tick(self) -> typing.Iterator[py_trees.behaviour.Behaviour]:
        if self.status != Status.RUNNING:
            self.initialise()
            for c in self.children:
                if c.status != Status.INVALID:
                    c.stop(Status.INVALID)
            self.current_child = self.children[int(self.services.rng.integers(len(self.children)))] if self.children else None
        if self.current_child is None:
            self.stop(Status.FAILURE)
            yield self
            return
        yield from self.current_child.tick()
        self.status = self.current_child.status
        self.feedback_message = f"chose {self.current_child.name.rsplit('.', 1)[-1]}"
        if self.status != Status.RUNNING:
            self.stop(self.status)
        yield self
