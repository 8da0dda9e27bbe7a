"""balero's one parallel map, on joblib: local worker processes, or a Dask cluster when one is given.

Every parallel step of balero goes through :func:`imap` / :func:`parallel_map`: the learner's restarts
(``balero.learn.mixture``), the study's catch-conditioned searches and rollouts (``balero.study``), and the
presenter's trials and nominal search (``balero.demos.generate``, ``balero.demos.search``).

Where tasks run:

* with no joblib backend active, ``jobs`` <= 1 runs the tasks in this process, one after the other, and
  ``jobs`` > 1 runs them in that many joblib ``loky`` worker processes (one start method everywhere: loky
  starts fresh interpreters, never forks a process that holds Drake or BLAS threads; it also limits each
  worker's BLAS threads to cores / ``jobs``). Loky keeps its workers between calls, so a worker's caches (a
  built Drake diagram, a loaded library) serve the next call too.
* inside ``with joblib.parallel_config(backend=...)`` (for example ``backend="dask"`` with a
  ``distributed.Client``, which :func:`scheduler` sets up for ``--scheduler ADDRESS``), the tasks run on that
  backend, whatever ``jobs`` is, with the context's ``n_jobs`` (default -1: all of its workers).

Tasks carry only numpy arrays, dataclasses, plain values and integer seeds (from ``SeedSequence.spawn``); Drake
diagrams are built inside each worker and cached there (pydrake Systems, Contexts and Simulators do not pickle),
so no result depends on where, or in which order, a task ran.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

SCHEDULER_ENV = "BALERO_SCHEDULER"
"""Environment variable: the default of ``--scheduler`` (a Dask scheduler address)."""

CONNECT_TIMEOUT = "10s"
"""How long :func:`scheduler` waits for the scheduler before calling the address unreachable."""


def active_backend() -> tuple[bool, Any]:
    """Whether a joblib backend was set by ``joblib.parallel_config`` (or ``parallel_backend``), and its n_jobs.

    Returns:
        (explicit, n_jobs): ``explicit`` is True inside a context that named a backend; ``n_jobs`` is the
        context's value, or None when it set none.
    """
    from joblib import parallel as jp

    # joblib has no public "was a backend set?" (get_active_backend() returns a fresh loky backend either way),
    # so read the context's config as joblib itself does (_get_active_backend), with a fallback if it moves.
    try:
        default = jp.default_parallel_config
        config = getattr(jp._backend, "config", default)
        explicit = config["backend"] is not default["backend"]
        n_jobs = None if config["n_jobs"] is default["n_jobs"] else config["n_jobs"]
        return explicit, n_jobs
    except (AttributeError, KeyError, TypeError):  # pragma: no cover (a future joblib)
        backend, n_jobs = jp.get_active_backend()
        return type(backend).__name__ != "LokyBackend", n_jobs


def _owned(value):
    """``value`` with every numpy array that views a foreign buffer copied into memory of its own.

    A Dask worker's arrays are views onto the message it received, and some compiled routines refuse them
    (scipy's ``BSpline.design_matrix`` raised "Expected a 1-dim C contiguous array" on such a ``times``, though
    its flags say C-contiguous, aligned, writeable); copying gives every worker the arrays a local run has.
    Tuples, lists and dicts are walked; anything else is returned as it is.
    """
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.copy() if value.base is not None else value
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(_owned(v) for v in value)
    if isinstance(value, list):
        return [_owned(v) for v in value]
    if isinstance(value, dict):
        return {k: _owned(v) for k, v in value.items()}
    return value


WORKER_CACHE_ALLOWANCE = 2 << 30
"""Bytes a loky worker may grow by over its first task before loky calls it a leak and replaces it (loky's own
threshold is 300 MB). balero's workers keep what they built on purpose (``balero.study``: up to eight Drake
episode runners and a loaded library each, bounded): replaced, a worker loses them and builds them again, and
loky warns "A worker stopped while some jobs were given to the executor" once per study."""


def _allow_worker_caches() -> None:
    """In a loky worker: raise loky's leak threshold to :data:`WORKER_CACHE_ALLOWANCE` (a no-op elsewhere, or if
    loky moves the setting)."""
    try:
        from joblib.externals.loky import process_executor
    except ImportError:  # pragma: no cover (a joblib without loky)
        return
    if isinstance(getattr(process_executor, "_MAX_MEMORY_LEAK_SIZE", None), int):
        process_executor._MAX_MEMORY_LEAK_SIZE = max(process_executor._MAX_MEMORY_LEAK_SIZE, WORKER_CACHE_ALLOWANCE)


def _indexed(fn, index, task):
    """Worker: ``(index, fn(task))``, so results that arrive out of order find their place."""
    _allow_worker_caches()
    return index, fn(_owned(task))


def imap(fn: Callable, tasks: Sequence, jobs: int = 1, *, order: Iterable[int] | None = None
         ) -> Iterator[tuple[int, Any]]:
    """``(i, fn(tasks[i]))`` for every task, as each finishes (in any order).

    Args:
        fn: a module-level function (it is pickled by reference to the workers).
        tasks: the tasks, each picklable (arrays, dataclasses, plain values, integer seeds).
        jobs: local worker processes when no joblib backend is active (<= 1: in this process).
        order: the order to start the tasks in (a permutation of their indices), e.g. the longest first so that
            no worker is left alone with a long one at the end; default their own order. Only the schedule
            depends on it, never a result.

    Yields:
        (index into ``tasks``, result).
    """
    tasks = list(tasks)
    order = list(range(len(tasks))) if order is None else [int(i) for i in order]
    if sorted(order) != list(range(len(tasks))):
        raise ValueError(f"order must be a permutation of the {len(tasks)} task indices")
    explicit, context_jobs = active_backend()
    if not explicit and (jobs <= 1 or len(tasks) <= 1):
        for i in order:  # in this process: its caches are the workers' caches
            yield i, fn(tasks[i])
        return
    from joblib import Parallel, delayed, parallel_config

    if explicit:
        config = contextlib.nullcontext()  # the caller's backend (e.g. dask): honour it
        n_jobs = -1 if context_jobs is None else context_jobs
    else:
        config = parallel_config(backend="loky")
        n_jobs = min(jobs, len(tasks))
    with config:
        run = Parallel(n_jobs=n_jobs, return_as="generator_unordered")
        yield from run(delayed(_indexed)(fn, i, tasks[i]) for i in order)


def parallel_map(fn: Callable, tasks: Sequence, jobs: int = 1, *, progress: bool = False, desc: str | None = None,
                 unit: str = "task", order: Iterable[int] | None = None) -> list:
    """``[fn(t) for t in tasks]`` through :func:`imap`, results in the tasks' order, with a tqdm bar.

    Args:
        fn, tasks, jobs, order: as :func:`imap`.
        progress: show a progress bar (one tick per finished task).
        desc, unit: the bar's label and unit.

    Returns:
        The results, ``results[i] = fn(tasks[i])``.
    """
    from tqdm.auto import tqdm

    tasks = list(tasks)
    results = [None] * len(tasks)
    with tqdm(total=len(tasks), desc=desc, unit=unit, disable=not progress) as bar:
        for i, res in imap(fn, tasks, jobs, order=order):
            results[i] = res
            bar.update()
    return results


def default_scheduler() -> str | None:
    """The scheduler address in ``BALERO_SCHEDULER``, or None when it is unset or empty."""
    return os.environ.get(SCHEDULER_ENV) or None


def add_scheduler_argument(parser) -> None:
    """Adds ``--scheduler ADDRESS`` (default ``$BALERO_SCHEDULER``) to an argparse parser."""
    parser.add_argument("--scheduler", metavar="ADDRESS", default=default_scheduler(),
                        help="run every parallel step on the Dask cluster at ADDRESS (e.g. tcp://host:8786; "
                             f"default ${SCHEDULER_ENV}) instead of --jobs local processes")


@contextlib.contextmanager
def scheduler(address: str | None):
    """Within the block, every balero parallel step runs on the Dask cluster at ``address``.

    A ``distributed.Client(address)`` and ``joblib.parallel_config(backend="dask")``. The workers need balero
    installed, and any file a task names (a library directory) at the same path, e.g. on a shared file system.

    Args:
        address: the scheduler's address (``tcp://host:8786``); None or "" runs locally (nothing changes).

    Yields:
        The client, or None without an address.

    Raises:
        ValueError: without dask's distributed installed, or when the scheduler cannot be reached.
    """
    if not address:
        yield None
        return
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--scheduler needs dask's distributed: pip install 'balero[dask]'") from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError, TypeError) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        raise ValueError(f"cannot reach the Dask scheduler at {address!r}: {reason}") from None
    from joblib import parallel_config

    with client, parallel_config(backend="dask"):
        yield client
