"""The thread configuration every entry point runs with: the one the benchmarks measure.

torch's default intra-op pool (a thread per core) and numpy's BLAS pool spin against each other and against any other
busy process: on a busy 2-core machine a mission ran 5-10x slower with them. `run`, `eval`, `collect`, every worker
and every benchmark call `hold_threads` first, so users get the speed that `infer-bt bench` reports.
"""

from __future__ import annotations

import os

DEFAULT_THREADS = 1


def hold_threads(n: int = DEFAULT_THREADS) -> None:
    """Hold torch (intra-op, and inter-op where still possible) and every BLAS / OpenMP pool to ``n`` threads, for this
    process and for the processes it starts."""
    if n < 1:
        raise ValueError("threads must be at least 1")
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(n)  # inherited by worker processes before they import anything
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # only settable before the first parallel work; then it has its default already
        pass
    threadpool_limits(n)  # stays in force: the object is not used as a context manager
