"""Merge moves at the end of a restart's template-selection phase (docs/math.md §14).

VB ascends F locally, and a true cluster can end up split over two components that no single update joins (seen
on the shipped demonstrations: one style alone is best fitted by one template, yet restarts from several
components keep it as two or three). A merge move joins two components and lets VB re-estimate; it is kept only
when it raises F, so the model and its bound are unchanged.

This module does not import the engine: :func:`merge_moves` is handed the engine's runner
(:func:`balero.learn.engine.run_restart`), which calls it, so that the two form no import cycle.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from balero.learn import parameters

logger = logging.getLogger(__name__)

MERGE_MIN_GAIN = 1e-9  # relative: a merge must raise F by more than rounding to be kept


def merge_candidates(L: np.ndarray, r: np.ndarray, n: int) -> list[tuple[int, int]]:
    """The ``n`` most promising merges (keep k, absorb l), most promising first.

    A merge of l into k is promising when l's members lose little log-likelihood under k: the score is the
    responsibility-weighted mean of L[n, k] - L[n, l] over l's members (L from the last E-step), and each
    unordered pair is tried in its better direction only.

    Args:
        L: (N, K) per-sequence, per-component bounds L_nk of the last E-step.
        r: (N, K) q(z^n = k).
        n: how many pairs to return (fewer when K is small).

    Returns:
        (keep, absorb) pairs of component indices into the columns of ``r``.
    """
    mass = r.sum(axis=0)
    score = (r * L).sum(axis=0)  # sum_n r_nl L_nl, per l
    cross = L.T @ r  # cross[k, l] = sum_n r_nl L_nk
    gain = (cross - score[None, :]) / np.maximum(mass, 1e-300)[None, :]  # (keep k, absorb l)
    K = r.shape[1]
    pairs = sorted(((gain[k, l], k, l) for k in range(K) for l in range(K) if k != l), reverse=True)
    seen, out = set(), []
    for _, k, l in pairs:
        if frozenset((k, l)) not in seen:
            seen.add(frozenset((k, l)))
            out.append((k, l))
        if len(out) == n:
            break
    return out


def _without(restart, stay=None):
    """The variational state of ``restart`` (its history dropped), restricted to the components ``stay``."""
    stay = np.arange(restart.r.shape[1]) if stay is None else stay
    return type(restart)(r=restart.r[:, stay], post=parameters.take(restart.post, stay),
                         hyper=parameters.take(restart.hyper, stay), gamma=restart.gamma, K0=restart.K0,
                         components=np.asarray(restart.components)[stay], n_iter=restart.n_iter)


def merge_moves(data, settings, incumbent, run: Callable):
    """Merge moves from ``incumbent`` (see ``BayesianLGSSMMixture``'s ``merge_moves``).

    Each round takes the ``settings.merge_moves`` most promising pairs (:func:`merge_candidates`); for each, one
    component absorbs the other's responsibilities and parameters are re-estimated by up to ``settings.merge_iter``
    VB rounds. The incumbent, unmerged, is given the same rounds, so that a candidate is judged by its merge and not
    by the extra rounds (an unconverged incumbent still gains from them); the first candidate whose bound beats the
    continued incumbent's is kept and a new round starts. When none does, the incumbent is returned as it was (not
    continued), so a fit without kept merges is the fit without merge moves.

    Args:
        data: the packed sequences (:class:`balero.learn.statistics.SequenceData`).
        settings: the fit's :class:`balero.learn.engine.Settings`.
        incumbent: the :class:`balero.learn.engine.RestartState` at the end of template selection, with its ``L``
            and ``lower_bounds``.
        run: the engine's ``run_restart(data, settings, state, max_iter)``.

    Returns:
        (the final restart, the accepted merges as dicts, the number of candidates tried).
    """
    trial_settings = settings._replace(mu_refine_iter=0, merge_moves=0)
    accepted, trials = [], 0
    while incumbent.r.shape[1] > 1:
        control = run(data, trial_settings, _without(incumbent), settings.merge_iter).lower_bound
        for keep, absorb in merge_candidates(incumbent.L, incumbent.r, settings.merge_moves):
            trials += 1
            r = incumbent.r.copy()
            r[:, keep] += r[:, absorb]
            state = _without(incumbent._replace(r=r), np.delete(np.arange(r.shape[1]), absorb))
            out = run(data, trial_settings, state, settings.merge_iter)
            before = incumbent.lower_bound
            if out.lower_bound > control + MERGE_MIN_GAIN * abs(control):
                accepted.append(dict(kept=int(incumbent.components[keep]), absorbed=int(incumbent.components[absorb]),
                                     bound_before=float(before), bound_unmerged=float(control),
                                     bound_after=float(out.lower_bound), rounds=int(out.n_iter - state.n_iter),
                                     n_templates=int(out.r.shape[1])))
                logger.info("merge kept: component %d absorbed %d, F %.6g -> %.6g", accepted[-1]["kept"],
                            accepted[-1]["absorbed"], before, out.lower_bound)
                incumbent = out  # its n_iter counts the merge's rounds
                break
        else:
            break
    return incumbent, accepted, trials
