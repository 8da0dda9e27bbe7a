"""Movements executed on the arm in Drake, one episode per task, in worker processes (``balero.sim``)."""

from __future__ import annotations

from balero.parallel import parallel_map
from balero.study.worker import FAILED_EPISODE, RESULT_FIELDS, worker_meshcat


def run_episode(task):
    """One episode (a worker of ``execute``) of a 14-dim joint trajectory. Returns the result fields as plain values.

    ``task`` is ``(times, x, correction, seed, record)``, optionally followed by the keyword arguments of
    ``balero.sim.meshcat_tools.replay_caption`` (template, generation) for the caption of the replay at ``record``;
    or a dict, a re-planning task (``balero.study.replanning.run_replan_episode``).
    """
    if isinstance(task, dict):
        from balero.study.replanning import run_replan_episode

        return run_replan_episode(task)
    from balero.sim import simulate_episode
    from balero.sim.reference_checks import ImplausibleReferenceError

    times, x, correction, seed, record, *caption = task
    try:
        result = simulate_episode((times, x), correction=correction, seed=seed, record=record,
                                  meshcat=worker_meshcat() if record else None)
        if record and caption:
            from balero.sim.meshcat_tools import replay_caption, set_caption

            set_caption(record, replay_caption(result, **caption[0]))
    except (RuntimeError, ImplausibleReferenceError) as err:
        # A generated movement can be violent enough for the contact solver to fail (e.g. SAP's "factorization
        # not ready"), or be refused at the door (past a joint limit): that movement did not catch; keep the
        # reason instead of losing the whole study.
        return {**FAILED_EPISODE, "error": str(err).splitlines()[0][:200]}
    from balero.library import to_jsonable

    return {"error": None, **to_jsonable({name: getattr(result, name, None) for name in RESULT_FIELDS})}


def execute(tasks, jobs, *, progress=True, desc="executing"):
    """Run rollout tasks ``(times, x, correction, seed, record[, caption])`` (see ``run_episode``) in ``jobs``
    processes (or on the active joblib backend, :mod:`balero.parallel`); results in order."""
    return parallel_map(run_episode, tasks, jobs, progress=progress, desc=desc, unit="episode")
