"""`step_many`: the steps of many runs' policies in one forward — what a lockstep batch serves each tick.

Each run keeps its own `OODAwarePolicy` (a `fork`: its own recurrent state, alarm and goal chain, the nets shared).
A tick's steps of forks of one policy run as one batched encode (every run's cameras in one conv stack) and one
batched detector pass (`Detector.evaluate_many`); each run's posterior and recurrent decode are its own
(`detector.posterior_of_each`), since a linear layer's or a GRU's matrix product over more rows rounds differently.
The alarm, the bins and the goal chain then run per run, as in `OODAwarePolicy.step`.

On this project's machines a batched step gives each run the serial step's numbers bit for bit (tested: whole sweeps,
`tests/test_lockstep.py`). The convolution library or the BLAS may pick other kernels for other batch sizes on other
CPUs; ``invariant`` steps each run alone, which gives the serial numbers anywhere.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..policy.model import to_input
from ..robot import Observation
from .detector import ACTION, GRADIENT

StepResult = tuple[object, BaseException | None, float]  # (the Perception or None, the error or None, seconds)


def _alone(policy, obs: Observation) -> StepResult:
    t0 = time.perf_counter()
    try:
        return policy.step(obs), None, time.perf_counter() - t0
    except Exception as e:  # noqa: BLE001 - the run whose step raised gets the fault, the others go on
        return None, e, time.perf_counter() - t0


def batchable(policies: list) -> bool:
    """Whether these policies' steps can share one forward: forks of one `OODAwarePolicy` (the same model and
    detector), with a detector whose reading needs no gradient of its own frame, and a model that can (a wrapped
    module, `ModulePolicy`, keeps one pass at a time)."""
    from .policy import OODAwarePolicy

    first = policies[0]
    return (len(policies) > 1 and all(isinstance(p, OODAwarePolicy) for p in policies)
            and all(p.model is first.model and p.detector is first.detector for p in policies)
            and GRADIENT not in first.detector.needs and getattr(first.model, "batchable", True))


def step_many(policies: list, observations: list[Observation], invariant: bool = False) -> list[StepResult]:
    """Each policy's step on its observation, in one batched forward where `batchable` (else, or with
    ``invariant``, each alone); for each: its `Perception` or the exception its step raised, and its share of the
    seconds spent. A failure of the shared forward falls back to stepping each alone, so a fault is always its own
    run's."""
    if invariant or not batchable(policies):
        return [_alone(p, o) for p, o in zip(policies, observations)]
    t0 = time.perf_counter()
    goal_keys = [p._goal_key for p in policies]
    try:
        model, detector = policies[0].model, policies[0].detector
        inputs = [p.step_input(o) for p, o in zip(policies, observations)]
        # stacked as images, then converted once: the tensor keeps the channels-last layout the step's convs and
        # `fast_path.elu_pool_` run fastest on (a torch.cat of converted inputs would not)
        fwd = detector.encode(model, to_input(np.stack([images for images, _ in inputs])))
        previous = [p.state for p in policies]
        with torch.no_grad():  # each run's decode alone: a batched GRU's products round differently (`posterior_of_each`)
            decoded = [model.decode(fwd.mu.detach()[i : i + 1, None], s) for i, s in enumerate(previous)]
        act = torch.cat([a for a, _ in decoded])
        if ACTION in detector.needs:
            fwd.extra["action"] = act[:, 0]
        n = len(policies)
        evaluations = detector.evaluate_many(fwd, model, n)
        frames = fwd.split(n)
    except Exception:  # noqa: BLE001 - stepped alone instead, each fault its own run's
        for p, key in zip(policies, goal_keys):
            p._goal_key = key
        return [_alone(p, o) for p, o in zip(policies, observations)]
    out: list[tuple[object, BaseException | None]] = []
    for i, (p, obs) in enumerate(zip(policies, observations)):
        try:
            out.append((p.step_output(obs, frames[i], decoded[i][0], decoded[i][1], previous[i], inputs[i][1],
                                      evaluations[i]), None))
        except Exception as e:  # noqa: BLE001 - this run's fault only
            out.append((None, e))
    share = (time.perf_counter() - t0) / n
    return [(r, e, share) for r, e in out]
