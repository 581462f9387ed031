"""BehaviorTree.CPP's standard nodes, so a tree authored in Groot2 with them loads as it is.

Each has BT.CPP's name, parameters and semantics (BT.CPP v4's documentation of its node library). Time is the
robot's (the latest observation's, `Services.now`), never the wall clock, so a run stays a function of its seed.
py_trees ticks a node once per tick: where BT.CPP re-ticks a child within the same tick (a retry after a failure),
the child is re-ticked on the next one.

Controls map onto py_trees' composites in the palette (`palette`): ``Sequence`` and ``Fallback`` keep their running
child (py_trees ``memory: true``), ``ReactiveSequence`` / ``ReactiveFallback`` re-tick from the first child
(``memory: false``), ``SequenceWithMemory`` is a Sequence with memory.
"""

import typing

import py_trees
from py_trees.common import Status
from py_trees.ports import PortsMixin

from .base import ServiceBehaviour
from .params import Attempts, Milliseconds
from .services import Services


class _Decorator(PortsMixin, py_trees.decorators.Decorator):
    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, services: Services, **kwargs: typing.Any):
        super().__init__(name=name, child=child, **kwargs)
        self.services = services


class RetryUntilSuccessful(_Decorator):
    """Tick the child again after a failure, up to ``num_attempts`` attempts (-1: without end).

    Args:
        num_attempts: attempts before FAILURE.
    """

    STATUSES = "SUCCESS when an attempt succeeds; RUNNING while attempting; FAILURE after the last failed attempt"

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, services: Services, num_attempts: Attempts,
                 **kwargs: typing.Any):
        super().__init__(name=name, child=child, services=services, **kwargs)
        if num_attempts == 0:
            raise ValueError("num_attempts must be -1 (without end) or at least 1")
        self.num_attempts, self.failures = num_attempts, 0

    def initialise(self) -> None:
        self.failures = 0

    def update(self) -> Status:
        if self.decorated.status != Status.FAILURE:
            self.feedback_message = f"attempt {self.failures + 1}"
            return self.decorated.status
        self.failures += 1
        self.feedback_message = f"{self.failures} failed of {self.num_attempts}"
        return Status.FAILURE if self.failures == self.num_attempts else Status.RUNNING


class Repeat(_Decorator):
    """Tick the child again after each success, ``num_cycles`` successes in all (-1: without end); a failure ends it.

    Args:
        num_cycles: successes before SUCCESS (BT.CPP's name).
        num_success: the same, by py_trees' name (its ``Repeat``, which this replaces with the same semantics).
    """

    STATUSES = "SUCCESS after num_cycles successes; RUNNING between them; FAILURE as soon as the child fails"

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, services: Services,
                 num_cycles: Attempts | None = None, num_success: Attempts | None = None, **kwargs: typing.Any):
        super().__init__(name=name, child=child, services=services, **kwargs)
        if (num_cycles is None) == (num_success is None):
            raise ValueError("give one of num_cycles or num_success")
        n = num_cycles if num_cycles is not None else num_success
        if n == 0:
            raise ValueError("num_cycles must be -1 (without end) or at least 1")
        self.num_cycles, self.successes = n, 0

    def initialise(self) -> None:
        self.successes = 0

    def update(self) -> Status:
        if self.decorated.status != Status.SUCCESS:
            return self.decorated.status
        self.successes += 1
        self.feedback_message = f"{self.successes} of {self.num_cycles}"
        return Status.SUCCESS if self.successes == self.num_cycles else Status.RUNNING


class KeepRunningUntilFailure(_Decorator):
    """RUNNING while the child succeeds or runs (it is ticked afresh after each success); FAILURE when it fails."""

    STATUSES = "RUNNING until the child fails, then FAILURE"

    def update(self) -> Status:
        return Status.FAILURE if self.decorated.status == Status.FAILURE else Status.RUNNING


class ForceSuccess(_Decorator):
    """SUCCESS whatever the child returns, once it has finished (RUNNING while it runs)."""

    STATUSES = "RUNNING while the child runs, else SUCCESS"

    def update(self) -> Status:
        return Status.RUNNING if self.decorated.status == Status.RUNNING else Status.SUCCESS


class ForceFailure(_Decorator):
    """FAILURE whatever the child returns, once it has finished (RUNNING while it runs)."""

    STATUSES = "RUNNING while the child runs, else FAILURE"

    def update(self) -> Status:
        return Status.RUNNING if self.decorated.status == Status.RUNNING else Status.FAILURE


class Delay(_Decorator):
    """Wait ``delay_msec`` of the robot's time before ticking the child, then return what it returns.

    Args:
        delay_msec: the wait.
    """

    STATUSES = "RUNNING while waiting, then the child's status"

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, services: Services, delay_msec: Milliseconds,
                 **kwargs: typing.Any):
        super().__init__(name=name, child=child, services=services, **kwargs)
        self.delay_s, self.start_s = delay_msec / 1000.0, 0.0

    def initialise(self) -> None:
        self.start_s = self.services.now

    def tick(self) -> typing.Iterator[py_trees.behaviour.Behaviour]:
        if self.status != Status.RUNNING:
            self.initialise()
        if self.services.now - self.start_s < self.delay_s - 1e-9:
            self.status = Status.RUNNING
            self.feedback_message = f"waiting {self.delay_s - (self.services.now - self.start_s):.1f} s more"
            yield self
            return
        yield from super().tick()

    def update(self) -> Status:
        return self.decorated.status


class Timeout(_Decorator):
    """FAILURE (the child stopped) when the child still runs ``msec`` of the robot's time after it started.

    Args:
        msec: the child's time limit.
    """

    STATUSES = "the child's status; FAILURE once it has run longer than msec"

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, services: Services, msec: Milliseconds,
                 **kwargs: typing.Any):
        super().__init__(name=name, child=child, services=services, **kwargs)
        self.limit_s, self.start_s = msec / 1000.0, 0.0

    def initialise(self) -> None:
        self.start_s = self.services.now

    def update(self) -> Status:
        if self.decorated.status == Status.RUNNING and self.services.now - self.start_s >= self.limit_s - 1e-9:
            self.feedback_message = f"timed out after {self.limit_s:g} s"
            return Status.FAILURE
        return self.decorated.status


class Sleep(ServiceBehaviour):
    """RUNNING for ``msec`` of the robot's time, then SUCCESS (the robot's last command is not repeated: it holds).

    Args:
        msec: how long.
    """

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}
    STATUSES = "RUNNING while sleeping, then SUCCESS"

    def __init__(self, name: str, services: Services, msec: Milliseconds, **kwargs: typing.Any):
        super().__init__(name=name, services=services, **kwargs)
        self.duration_s, self.start_s = msec / 1000.0, 0.0

    def initialise(self) -> None:
        self.start_s = self.services.now

    def update(self) -> Status:
        if self.services.now - self.start_s < self.duration_s - 1e-9:
            self.robot.hold()
            self.feedback_message = "sleeping"
            return Status.RUNNING
        return Status.SUCCESS


class AlwaysSuccess(ServiceBehaviour):
    """SUCCESS."""

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}
    STATUSES = "SUCCESS"

    def update(self) -> Status:
        return Status.SUCCESS


class AlwaysFailure(ServiceBehaviour):
    """FAILURE."""

    INPUT_PORTS: dict = {}
    OUTPUT_PORTS: dict = {}
    STATUSES = "FAILURE"

    def update(self) -> Status:
        return Status.FAILURE


BTCPP_NODES: tuple[type, ...] = (RetryUntilSuccessful, Repeat, KeepRunningUntilFailure, ForceSuccess, ForceFailure,
                                 Delay, Timeout, Sleep, AlwaysSuccess, AlwaysFailure)
