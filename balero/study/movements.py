"""A template's movements: sampled the paper's way (docs/math.md §10), and conditioned on a predicted catch
(``balero.conditioning``) in worker processes."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from balero.parallel import parallel_map


def generate_movements(library, template, n, seed):
    """``n`` movements sampled from ``template`` and its noise-free mean, each (T, obs_dim)."""
    X, _ = library.sample(n, template=template, random_state=np.random.default_rng(seed), noise=True)
    mean, _ = library.sample(1, template=template, random_state=np.random.default_rng(seed), noise=False)
    return list(X), mean[0]


# --------------------------------------------------------------------------------------------- execution


_WORKER_CACHE: dict = {}
"""Per process: loaded libraries by (directory, fingerprint), and samplers by (directory, fingerprint, template,
options). Workers outlive a call (loky and Dask keep theirs), so the key holds the library's fingerprint: a new
library saved at the same path is loaded again, never served stale."""


def _library_fingerprint(library_dir) -> str:
    """sha256 of the files of the library directory (names and bytes): what the workers' cache is keyed by."""
    import hashlib

    digest = hashlib.sha256()
    for path in sorted(Path(library_dir).iterdir()):
        if path.is_file():
            digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


SEARCHES_TOGETHER = 5
"""Catch-conditioned searches of one template run side by side in one worker task
(``CatchConditionedSampler.sample_many``): they share the forward model's runs, whose cost per step grows far
slower than the number of paths (``benchmarks/bench_forward_model.py``), and the results are those of searching
one at a time."""


def _condition_task(task):
    """Worker: catch-conditioned movements of template k of the library saved at ``library_dir``, one per seed."""
    from balero.conditioning import TemplateCatchSampler
    from balero.library import TemplateLibrary

    library_dir, fingerprint, k, seeds, options = task
    key = (library_dir, fingerprint, k, repr(sorted(options.items())))  # repr: option values may be lists
    if key not in _WORKER_CACHE:
        if (library_dir, fingerprint) not in _WORKER_CACHE:
            stale = [old for old in _WORKER_CACHE if old[0] == library_dir]  # an older library at this path
            for old in stale:
                del _WORKER_CACHE[old]
            # once per worker, not per template
            _WORKER_CACHE[(library_dir, fingerprint)] = TemplateLibrary.load(library_dir)
        library = _WORKER_CACHE[(library_dir, fingerprint)]
        _WORKER_CACHE[key] = TemplateCatchSampler(library.model, k, sample_rate=library.sample_rate,
                                                     config=conditioning_config(options))
    t0 = time.perf_counter()
    found = _WORKER_CACHE[key].sample_many([np.random.default_rng(s) for s in seeds])
    seconds = (time.perf_counter() - t0) / len(seeds)  # searched together: the time is shared evenly
    names = ("predicted_catch", "predicted_entry_time", "predicted_miss_distance", "eps_norm", "eps0_norm", "attempts",
             "rollouts", "noise_scale", "component_draws")
    return [(m.movement, {**{name: getattr(m, name) for name in names}, "seconds": seconds},
             {"component": m.component, "base": m.base, "eps": m.eps}) for m in found]


def conditioning_config(options):
    from balero.conditioning import ConditioningConfig

    try:
        return ConditioningConfig(**dict(options or {}))
    except TypeError as err:
        raise ValueError(f"bad conditioning options {options!r}: {err}") from None


def template_seeds(seed: int, n_templates: int, template: int, n: int) -> list[int]:
    """The seeds of template ``template``'s ``n`` catch-conditioned searches in a study of master seed ``seed``
    over ``n_templates`` templates (what :func:`condition_movements` searches; ``benchmarks/replan_study_draws.py``
    draws the same movements again)."""
    return [int(s) for s in np.random.SeedSequence([seed, 1]).spawn(n_templates)[template].generate_state(n)]


def search_template(library_dir, template: int, seeds, options=None) -> list:
    """The catch-conditioned searches of one template for these seeds, in this process, as
    :func:`condition_movements` runs them: a list of (movement, info, plan) per seed."""
    tasks = _template_tasks(library_dir, _library_fingerprint(library_dir), template, seeds, options)
    return [found for task in tasks for found in _condition_task(task)]


def _template_tasks(library_dir, fingerprint, template, seeds, options) -> list[tuple]:
    """One template's searches as ``_condition_task`` tasks of up to ``SEARCHES_TOGETHER`` seeds each."""
    seeds = [int(s) for s in seeds]
    return [(str(library_dir), fingerprint, int(template), seeds[i:i + SEARCHES_TOGETHER], dict(options or {}))
            for i in range(0, len(seeds), SEARCHES_TOGETHER)]


def condition_movements(library_dir, n_templates, n, seed, *, options=None, jobs=1, progress=True):
    """``n`` catch-conditioned movements per template (``balero.conditioning``), searched in ``jobs`` processes
    (or on the active joblib backend, :mod:`balero.parallel`).

    Returns:
        (movements, infos, plans): per template a list of ``n`` (T, 14) arrays, a list of ``n`` dicts (predicted
        catch, entry time, miss distance, |eps|, attempts, rollouts, seconds: the wall time of the searches run
        together, :data:`SEARCHES_TOGETHER` at a time, shared evenly among them), and a list of ``n`` dicts of
        what a re-planner starts from (component, base X_0 (T, 14), eps (H,); ``balero.replanning``).
    """
    fingerprint = _library_fingerprint(library_dir)
    tasks = []
    for k in range(n_templates):
        tasks += _template_tasks(library_dir, fingerprint, k, template_seeds(seed, n_templates, k, n), options)
    results = parallel_map(_condition_task, tasks, jobs, progress=progress, desc="conditioning on a catch",
                           unit="batch")
    flat = [found for batch in results for found in batch]  # tasks are in template order, n movements each
    movements = [[flat[k * n + i][0] for i in range(n)] for k in range(n_templates)]
    infos = [[flat[k * n + i][1] for i in range(n)] for k in range(n_templates)]
    plans = [[flat[k * n + i][2] for i in range(n)] for k in range(n_templates)]
    return movements, infos, plans
