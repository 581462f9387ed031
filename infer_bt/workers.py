"""Independent jobs (evaluation runs, demonstration episodes) in parallel: local worker processes, or Ray tasks on a
running cluster or a local Ray instance. Results come back in submission order, whatever order they finish in, so a
sweep gives the same output with any number of workers.

A job is ``fn(job)`` with ``fn`` a module-level function (it is sent by reference). A job that raises does not sink
the sweep: its result is a `JobError` naming the exception. Each worker holds its threads (`hold_threads`) before it
runs anything, and keeps what ``fn`` caches (a loaded model) for its later jobs.
"""

from __future__ import annotations

import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, Callable, Sequence

from .threads import hold_threads


@dataclass(frozen=True)
class JobError:
    """What a failed job returns: the exception's type and message, and the worker's traceback."""

    kind: str
    message: str
    trace: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.message}"


def _guarded(fn: Callable[[Any], Any], job: Any) -> Any:
    try:
        return fn(job)
    except Exception as e:  # noqa: BLE001 - one failed job is reported in its row, the sweep goes on
        return JobError(type(e).__name__, (str(e).splitlines() or [""])[0], traceback.format_exc())


def _ray_job(fn: Callable[[Any], Any], job: Any, threads: int) -> Any:
    hold_threads(threads)
    return _guarded(fn, job)


def connect_ray(address: str, threads: int) -> None:
    """Connect to a Ray cluster: ``auto`` (a running one, else a local instance), ``local`` (a new local instance)
    or an address (``ray://head:10001``, ``head:6379``)."""
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install 'infer-bt[ray]'") from None
    if ray.is_initialized():
        return
    env = {"env_vars": {v: str(threads) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}}
    opts = {"runtime_env": env, "include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address == "local":
        ray.init(**opts)
        return
    try:
        ray.init(address=address, **opts)
    except ConnectionError:
        if address != "auto":
            raise ValueError(f"--ray {address}: no Ray cluster answers there") from None
        ray.init(**opts)


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int = 1, ray: str | None = None,
             threads: int = 1, on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``[fn(job) for job in jobs]``, serially (``workers`` 1), in ``workers`` local processes, or as Ray tasks.

    ``on_done(i, result)`` is called as each job finishes (for a progress bar), in completion order.
    """
    results: list[Any] = [None] * len(jobs)

    def done(i: int, r: Any) -> None:
        results[i] = r
        if on_done:
            on_done(i, r)

    if ray is not None:
        import ray as ray_mod

        connect_ray(ray, threads)
        task = ray_mod.remote(num_cpus=threads)(_ray_job)
        refs = [task.remote(fn, job, threads) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        pending = list(refs)
        while pending:
            ready, pending = ray_mod.wait(pending, num_returns=1)
            for ref in ready:
                done(index[ref], ray_mod.get(ref))
        return results
    hold_threads(threads)
    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            done(i, _guarded(fn, job))
        return results
    # spawn, not fork: a forked torch process can deadlock on locks its parent's threads held
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=get_context("spawn"),
                             initializer=hold_threads, initargs=(threads,)) as pool:
        futures = {pool.submit(_guarded, fn, job): i for i, job in enumerate(jobs)}
        for f in as_completed(futures):
            i = futures[f]
            try:
                done(i, f.result())
            except Exception as e:  # noqa: BLE001 - a worker that died (killed, out of memory) fails its job only
                done(i, JobError(type(e).__name__, str(e) or "the worker process died", ""))
    return results
