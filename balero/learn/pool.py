"""Restarts in worker processes (``n_jobs`` > 1); each result depends only on its settings and seed."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context

from balero.learn.engine import RestartState, Settings, seeded_restart

_BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def run_in_processes(data_arrays: tuple, job_settings: list[Settings], jobs: list[int], seeds: list[int],
                     workers: int, verbose: int = 0) -> list[RestartState]:
    """Run :func:`balero.learn.engine.seeded_restart` for every job in ``workers`` spawned processes.

    Args:
        data_arrays: (v, lengths) of the packed sequences.
        job_settings: each restart's settings.
        jobs: each restart's K0.
        seeds: each restart's seed.
        workers: worker processes.
        verbose: > 0 shows a progress bar over restarts.

    Returns:
        The restarts, in the order of ``jobs``.
    """
    # One BLAS thread per worker when there are as many workers as cores; set before the workers start.
    threads = str(max(1, (os.cpu_count() or 1) // workers))
    saved = {k: os.environ.get(k) for k in _BLAS_VARIABLES}
    os.environ.update({k: threads for k in saved})
    try:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            # Largest K0 first: a restart's cost grows with its components, and starting the long ones first
            # keeps a worker from being left alone with one at the end (longest-processing-time scheduling).
            # Each restart depends only on its settings and seed, so the order changes no result.
            longest_first = sorted(range(len(jobs)), key=lambda i: -jobs[i])
            futures = {
                pool.submit(seeded_restart, data_arrays, job_settings[i], jobs[i], seeds[i], False): i
                for i in longest_first
            }
            results = [None] * len(jobs)
            bar = None
            if verbose > 0:
                from tqdm.auto import tqdm

                bar = tqdm(total=len(futures), desc="restarts")
            for fut in as_completed(futures):
                res = fut.result()
                results[futures[fut]] = res
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(bound=f"{res.lower_bound:.6g}", templates=res.n_templates)
            if bar is not None:
                bar.close()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return results
