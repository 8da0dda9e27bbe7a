"""Restarts in parallel (``n_jobs`` > 1, or an active joblib backend); each result depends only on its settings and
seed, so no result depends on where it ran."""

from __future__ import annotations

from balero.learn.engine import RestartState, Settings, seeded_restart


def run_in_processes(data_arrays: tuple, job_settings: list[Settings], jobs: list[int], seeds: list[int],
                     workers: int, verbose: int = 0) -> list[RestartState]:
    """Run :func:`balero.learn.engine.seeded_restart` for every job through :func:`balero.parallel.imap`.

    ``workers`` loky processes (each limited to cores / workers BLAS threads), or the active joblib backend (a
    Dask cluster under ``joblib.parallel_config(backend="dask")``).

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
    from balero.parallel import imap

    # Largest K0 first: a restart's cost grows with its components, and starting the long ones first keeps a
    # worker from being left alone with one at the end (longest-processing-time scheduling).
    tasks = [(data_arrays, job_settings[i], jobs[i], seeds[i], False) for i in range(len(jobs))]
    longest_first = sorted(range(len(jobs)), key=lambda i: -jobs[i])
    results: list = [None] * len(jobs)
    bar = None
    if verbose > 0:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), desc="restarts")
    try:
        for i, res in imap(_seeded_restart, tasks, workers, order=longest_first):
            results[i] = res
            if bar is not None:
                bar.update(1)
                bar.set_postfix(bound=f"{res.lower_bound:.6g}", templates=res.n_templates)
    finally:
        if bar is not None:
            bar.close()
    return results


def _seeded_restart(task: tuple) -> RestartState:
    return seeded_restart(*task)
