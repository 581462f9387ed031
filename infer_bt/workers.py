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
    import os

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # a sweep sends nothing anywhere but to its cluster
    env = {"env_vars": {v: str(threads) for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}}
    opts = {"runtime_env": env, "include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address == "local":
        ray.init(**opts)
        return
    if address.split(":")[0] in ("127.0.0.1", "localhost"):  # a cluster on this machine: the driver stays on loopback
        opts["_node_ip_address"] = "127.0.0.1"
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


def job_error(e: BaseException) -> JobError:
    """The `JobError` of an exception caught outside `_guarded` (a job of a lockstep batch)."""
    return JobError(type(e).__name__, (str(e).splitlines() or [""])[0],
                    "".join(traceback.format_exception(type(e), e, e.__traceback__)))


def run_batched(fn: Callable[..., list], jobs: Sequence[Any], batch: int, workers: int = 1, ray: str | None = None,
                threads: int = 1, invariant: bool = False, on_done: Callable[[int, Any], None] | None = None,
                per_chunk: int = 4) -> list[Any]:
    """`run_jobs` for jobs run ``batch`` at a time in lockstep within each worker (`mission.lockstep`).

    The jobs go out in contiguous chunks of about ``per_chunk`` batches (at least one chunk per worker): ``fn((jobs,
    batch, invariant))`` runs one chunk and returns its results in order. A chunk whose worker failed gives its
    `JobError` to each of its jobs. The results come back in job order, and ``on_done(i, result)`` is called for
    each job as its chunk finishes; in this process (one worker, no Ray) all jobs are one chunk, and ``fn`` calls
    ``on_done`` itself as each job ends (``fn(chunk, on_done=...)``).
    """
    if batch < 1:
        raise ValueError("batch must be at least 1")
    if workers <= 1 and ray is None:  # in this process: one chunk, each job reported as it ends
        hold_threads(threads)
        return fn((list(jobs), batch, invariant), on_done=on_done)
    n_chunks = max(1, min(len(jobs), max(workers, -(-len(jobs) // (batch * per_chunk)))))
    bounds = [round(k * len(jobs) / n_chunks) for k in range(n_chunks + 1)]
    chunks = [(list(jobs[a:b]), batch, invariant) for a, b in zip(bounds, bounds[1:]) if b > a]
    starts = [a for a, b in zip(bounds, bounds[1:]) if b > a]
    results: list[Any] = [None] * len(jobs)

    def chunk_done(k: int, out: Any) -> None:
        size = len(chunks[k][0])
        rows = out if isinstance(out, list) and len(out) == size else [out] * size
        for j, r in enumerate(rows):
            results[starts[k] + j] = r
            if on_done:
                on_done(starts[k] + j, r)

    run_jobs(fn, chunks, workers=workers, ray=ray, threads=threads, on_done=chunk_done)
    return results
