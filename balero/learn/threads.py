"""Running the learner's component loops in threads without oversubscribing the cores.

numpy releases the GIL inside its GEMMs, so independent component batches can run in threads. OpenBLAS would
then also split each GEMM over its own threads, and the two kinds of threads fight over the same cores: on the
2-core machine one K=50 E-step (N=124, T=500, H=35) took 0.9-1.0 s in 2 threads with OpenBLAS held to one
thread, and anywhere from 0.95 to 1.8 s without (timed side by side, 2026-12-14; ``benchmarks/bench_learn.py``
prints the figures of a fit). While our threads run, OpenBLAS is held to one thread with ``threadpoolctl``
when it is installed (it comes with scikit-learn); without it, the loops still run, only less predictably fast.
"""

from __future__ import annotations

import contextlib
from concurrent.futures import ThreadPoolExecutor

try:  # optional: the learner needs only numpy and scipy
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - exercised only without scikit-learn/threadpoolctl
    ThreadpoolController = None

_CONTROLLER = None
"""The process's ThreadpoolController, made on first use: finding the loaded BLAS libraries costs about 0.4 ms,
limiting them with a controller already made about 0.02 ms, which a re-planning update at 10 Hz can afford."""


def single_threaded_blas():
    """A context in which BLAS uses one thread (a no-op without threadpoolctl)."""
    global _CONTROLLER
    if ThreadpoolController is None:
        return contextlib.nullcontext()
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")


def run_interleaved(work, n_items: int, n_threads: int, workspace: dict | None, prefix: str) -> None:
    """Calls ``work(i, space)`` for every item i, thread j taking items j, j + n_threads, ...

    With one thread the items run here, in order, with ``workspace`` itself as their scratch space; with more,
    thread j owns the scratch space ``workspace[f"{prefix}{j}"]`` (kept between calls, like the workspace).
    Exceptions raised by ``work`` propagate.
    """
    n_threads = max(1, min(n_threads, n_items))
    if n_threads == 1:
        for i in range(n_items):
            work(i, workspace)
        return
    spaces = [None if workspace is None else workspace.setdefault(f"{prefix}{j}", {}) for j in range(n_threads)]
    with single_threaded_blas(), ThreadPoolExecutor(max_workers=n_threads) as pool:
        futures = [pool.submit(lambda j: [work(i, spaces[j]) for i in range(j, n_items, n_threads)], j)
                   for j in range(n_threads)]
        for fut in futures:
            fut.result()
