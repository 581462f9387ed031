"""Lockstep: many missions advanced tick by tick together, their policy steps served by one batched forward.

``run_lockstep(starts, batch)`` keeps up to ``batch`` runs going in this process. Every tick it advances each run's
`MissionRunner.tick` to the point where its ``Perceive`` hands out the policy's step (a `StepRequest`), serves all
of those steps together (`ood.batched_step.step_many`: one encode and one detector pass for the runs of one
policy), then lets each tick go on. A run that ends frees its slot, and the next mission fills it.

Each run keeps its own tree, blackboard (`BlackboardSpace`: py_trees' is process-wide), robot, random streams and
policy state (a `fork` of the process's policy). Nothing else is shared between runs, so a run's course does not
depend on which runs share its batch, nor in what order: it is the serial run's (`ood.batched_step` says where
that rests on the kernels, and what ``invariant`` guarantees).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from ..bt.blackboard_space import BlackboardSpace
from ..bt.services import StepRequest
from .runner import MissionRunner

PolicyFor = Callable[[str, "str | None"], Any]  # (policy name, detector) -> this slot's own fork of that policy
Start = Callable[[PolicyFor], tuple[MissionRunner, Callable[[MissionRunner], Any]]]


@dataclass
class _Slot:
    """One place in the batch: its forks of the policies it has run (kept for its later runs), and its run."""

    forks: dict = field(default_factory=dict)
    index: int = -1
    runner: MissionRunner | None = None
    finish: Callable[[MissionRunner], Any] | None = None
    space: BlackboardSpace | None = None
    ticking: Any = None  # the runner's tick in progress (a generator)

    def policy_for(self, name: str, detector: str | None = None):
        from ..ood.policy import shared_policy

        if (name, detector) not in self.forks:
            self.forks[(name, detector)] = shared_policy(name, detector).fork()
        return self.forks[(name, detector)]


def serve(requests: list[StepRequest], invariant: bool = False) -> None:
    """Step every request's policy on its observation: the requests of forks of one policy in one batched forward
    (`step_many`), any other alone. Each request gets its perception (or its error) and its share of the time."""
    from ..ood.batched_step import step_many

    groups: dict[tuple, list[StepRequest]] = {}
    for r in requests:
        p = r.policy
        key = (id(getattr(p, "model", p)), id(getattr(p, "detector", p)))
        groups.setdefault(key, []).append(r)
    for group in groups.values():
        observations = [r.observation for r in group if r.observation is not None]
        assert len(observations) == len(group)  # Perceive yields a request only once it has observed
        results = step_many([r.policy for r in group], observations, invariant)
        for r, (perception, error, seconds) in zip(group, results):
            r.perception, r.error, r.seconds = perception, error, seconds


def run_lockstep(starts: Sequence[Start], batch: int, invariant: bool = False,
                 on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """Run every mission ``starts[i]`` builds, ``batch`` at a time in lockstep; the result of each, in order.

    ``starts[i](policy_for)`` builds the runner, taking its policy from ``policy_for(name, detector)`` (the slot's
    own fork), and returns it with ``finish(runner)``, which gives the job's result from the ended run. An exception
    in either is that job's result (the others go on). ``on_done(i, result)`` is called as each job ends.
    """
    if batch < 1:
        raise ValueError("batch must be at least 1")
    results: list[Any] = [None] * len(starts)
    queue = list(range(len(starts)))[::-1]
    free = [_Slot() for _ in range(min(batch, len(starts)))]
    active: list[_Slot] = []

    def done(slot: _Slot, result: Any) -> None:
        results[slot.index] = result
        slot.runner, slot.finish, slot.space, slot.ticking = None, None, None, None
        if on_done:
            on_done(slot.index, result)

    def end(slot: _Slot) -> None:
        assert slot.runner is not None and slot.finish is not None and slot.space is not None
        with slot.space:
            try:
                slot.runner.end()
                result = slot.finish(slot.runner)
            except Exception as e:  # noqa: BLE001 - this job's result, the others go on
                result = e
        done(slot, result)

    def advance(slot: _Slot, waiting: list[tuple[_Slot, StepRequest]]) -> None:
        assert slot.space is not None
        with slot.space:
            try:
                waiting.append((slot, next(slot.ticking)))
            except StopIteration:
                slot.ticking = None

    try:
        while queue or active:
            while free and queue:  # fill the free slots
                slot = free.pop()
                slot.index, slot.space = queue.pop(), BlackboardSpace()
                with slot.space:
                    try:
                        slot.runner, slot.finish = starts[slot.index](slot.policy_for)
                        slot.runner.services.batched = True
                        slot.runner.begin()
                    except Exception as e:  # noqa: BLE001 - this job's result, the others go on
                        done(slot, e)
                        free.append(slot)
                        continue
                active.append(slot)
            waiting: list[tuple[_Slot, StepRequest]] = []
            for slot in active:  # one tick of every run, up to the step it hands out
                assert slot.runner is not None
                if not slot.runner.done:
                    slot.ticking = slot.runner.tick()
                    advance(slot, waiting)
            while waiting:  # serve the steps together, then let each tick go on
                serve([req for _, req in waiting], invariant)
                resumed: list[tuple[_Slot, StepRequest]] = []
                for slot, _ in waiting:
                    advance(slot, resumed)
                waiting = resumed
            for slot in [s for s in active if s.runner is not None and s.runner.done]:
                active.remove(slot)
                end(slot)
                free.append(slot)
    except KeyboardInterrupt as e:  # Ctrl-C between ticks: every run still going stops and ends as aborted
        for slot in active:
            assert slot.runner is not None and slot.space is not None
            with slot.space:
                if slot.ticking is not None:
                    slot.ticking.close()
                if not slot.runner.done:
                    slot.runner.fail(e)
            end(slot)
        raise
    return results


def run_chunk(starts: Sequence[Start], batch: int, invariant: bool = False,
              on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """`run_lockstep` for a chunk of a sweep (`workers.run_batched`): a job that raised gives its `JobError`, as a
    job run alone on a worker would."""
    from ..workers import job_error

    def row(r: Any) -> Any:
        return job_error(r) if isinstance(r, BaseException) else r

    done = (lambda i, r: on_done(i, row(r))) if on_done else None
    return [row(r) for r in run_lockstep(starts, batch, invariant, on_done=done)]
