"""The variational-Bayes engine of one restart: E-step, bound, and the outer iteration (docs/math.md §2-§9).

Everything here is a pure function of (data, settings, restart, rng), so that restarts can run in worker
processes (:mod:`balero.learn.pool`); the estimator (:mod:`balero.learn.mixture`) only chooses between them.

Notation: N sequences, K components (K0 at the start of a restart), T the longest length, H hidden, V observed;
``r`` (N, K) is q(z^n = k); ``L`` (N, K) the per-sequence, per-component bounds L_nk.

- :func:`e_step`: q(h | z = k) for every component, and L.
- :func:`lower_bound`, :func:`bound_terms`: F of docs/math.md §7 and what it is made of.
- :func:`initial_restart`, :func:`run_restart`, :func:`refine_restart`, :func:`seeded_restart`: a restart's
  starting point, its VB iterations, the free-mu_t phase of a kept restart, and one whole restart from a seed.
"""

from __future__ import annotations

import logging
import os
import time
from typing import NamedTuple

import numpy as np
from scipy.special import entr

from balero.learn import assignments, merges, parameters
from balero.learn.initialization import delay_embedding_moments, initial_responsibilities
from balero.learn.parameters import Hyperparameters, ParameterPosterior, Priors
from balero.learn.smoother import _buffer as smoother_buffer
from balero.learn.smoother import shared_covariances, smoothed_means
from balero.learn.statistics import CovarianceSums, SequenceData, make_sequence_data, sufficient_statistics
from balero.learn.threads import run_interleaved

logger = logging.getLogger(__name__)

DEAD_COMPONENT_MASS = 1e-6  # docs/math.md §8: drop k when sum_n r_nk < this
MONOTONE_RTOL = 1e-9  # docs/math.md §7: rounding allowance when checking that F does not decrease
# Threads of the E-step and of the statistics in a sequential fit (OpenBLAS held to one thread meanwhile,
# balero.learn.threads). The statistics' per-component GEMMs split well over the 2 cores (0.41 s against 0.69 s in
# one thread at K=50, benchmarks/bench_learn.py); the E-step's mean pass is limited by memory traffic and gains
# less (1.22 s against 1.32 s). One VB iteration with all 50 components alive: 1.87 s against 2.26 s.
FIT_THREADS = min(2, os.cpu_count() or 1)
THREAD_MIN_WORK = 2e7  # K * T * N * H under which one thread is faster (thread start-up, small GEMMs)
# Scratch memory of this process (smoothed means, mean-pass buffers), reused across iterations and restarts
# because first-touch page faults on fresh large arrays cost more than the arithmetic here; see clear_workspace.
_WORKSPACE: dict = {}


class Settings(NamedTuple):
    """The validated settings of one fit, shared by its restarts (picklable; built by
    :func:`balero.learn.settings.fit_settings` from the estimator's arguments, whose docstring says what each
    means)."""

    hidden_dim: int
    max_iter: int
    tol: float
    init_params: object  # one of settings.INIT_METHODS or (N,) int64 labels in the packed order
    assignment_update: str
    priors: Priors
    mu_precision: float
    mu_burn_in: int
    mu_refine_iter: int
    initial_mean_precision: float
    learn_initial_mean_precision: bool
    concentration: float
    learn_concentration: bool
    learn_ard: bool
    n_threads: int
    refine_restarts: str
    component_batch_size: int
    merge_moves: int
    merge_iter: int
    merge_tol: float
    steady_state_tol: float
    evidence_frames: float | None = None  # docs/math.md §15.3: the coarsened likelihood; None is the paper's
    power: float = 1.0  # docs/math.md §15.3: the tempered likelihood; 1 is the paper's
    hold_assignments: int = 0  # docs/math.md §9.5: rounds with q(z) held at a k-means or label start (mu_t not free)


def likelihood_power(lengths: np.ndarray, evidence_frames: float | None, power: float = 1.0) -> np.ndarray:
    """(N,) power beta_n = min(power, evidence_frames / T_n) of each sequence's likelihood (docs/math.md §15.3).

    A sequence then weighs in the bound, in q(z) and in q(Theta) as ``power`` times its frames, and as at most
    ``evidence_frames`` frames; ``power=1`` with ``evidence_frames=None`` gives beta = 1, the paper's likelihood.
    """
    lengths = np.asarray(lengths, dtype=float)
    beta = np.full_like(lengths, float(power))
    if evidence_frames is None:
        return beta
    return np.minimum(beta, float(evidence_frames) / lengths)


class RestartState(NamedTuple):
    """One restart: where its VB iterations stand, and the history that got it there.

    The first seven fields are the variational state (what :func:`run_restart` goes on from); the others are
    filled in by :func:`run_restart` and describe the run.

    Attributes:
        r: (N, K) q(z^n = k) of the live components, sequences in the packed order.
        post: q(Theta) of the live components.
        hyper: their hyperparameters.
        gamma: the Dirichlet concentration.
        K0: the number of components the restart started with.
        components: (K,) indices of the live components among the K0 initial ones.
        n_iter: update rounds since the restart was initialised.
        L: (N, K) L_nk of the last E-step (None before the first run).
        lower_bounds: F after every E-step of the last run (joined over runs by :func:`refine_restart`).
        converged: whether the template-selection phase met ``tol``.
        decreases: dicts (iteration, decrease, step), one per decrease of F (pruning steps excepted).
        prune_iterations: indices into ``lower_bounds`` after which dead components were dropped.
        phase_switches: indices into ``lower_bounds`` of F re-evaluated when mu_t became free.
        selection_bound: F at the end of the template-selection (``mu_mode``) phase, which ranks restarts.
        merges: the kept merge moves, dicts as ``BayesianLGSSMMixture.merges_``.
        merge_trials: merge candidates tried.
        bound_terms: the terms of the final F (:func:`bound_terms`).
        seed: the seed the restart was initialised from (None for a warm start).
        seconds: wall time of the restart.
    """

    r: np.ndarray
    post: ParameterPosterior
    hyper: Hyperparameters
    gamma: float
    K0: int
    components: np.ndarray
    n_iter: int = 0
    L: np.ndarray | None = None
    lower_bounds: list | tuple = ()
    converged: bool = False
    decreases: list | tuple = ()
    prune_iterations: list | tuple = ()
    phase_switches: list | tuple = ()
    selection_bound: float | None = None
    merges: list | tuple = ()
    merge_trials: int = 0
    bound_terms: dict | None = None
    seed: int | None = None
    seconds: float = 0.0

    @property
    def lower_bound(self) -> float:
        """The last F of ``lower_bounds``."""
        return self.lower_bounds[-1]

    @property
    def n_templates(self) -> int:
        """The number of live components."""
        return self.r.shape[1]


def clear_workspace() -> None:
    """Free this process's scratch memory (the estimator calls it at the end of a fit)."""
    _WORKSPACE.clear()


def e_step(
    data: SequenceData,
    post: ParameterPosterior,
    hyper: Hyperparameters,
    batch_size: int,
    tols: tuple[float, float],
    m_out: np.ndarray | None = None,
    keep_covariances: bool = True,
    workspace: dict | None = None,
    n_threads: int = 1,
):
    """q(h | z = k) for all components (docs/math.md §4, §9), batched over components and sequences.

    Component batches can run in ``n_threads`` threads (numpy releases the GIL in its GEMMs); a fit uses
    :data:`FIT_THREADS` for sequential restarts and one thread per worker process with ``n_jobs``. Results do not
    depend on the number of threads.

    Args:
        data: the packed sequences (standardised).
        post: q(Theta) of the K components.
        hyper: their hyperparameters.
        batch_size: components smoothed together.
        tols: (merge_tol, steady_state_tol) of :func:`balero.learn.smoother.shared_covariances`.
        m_out: optional (K, T, N, H) buffer that receives the smoothed means (time-major).
        keep_covariances: whether to return the covariance sums the statistics need.
        workspace: scratch buffers reused between calls.
        n_threads: threads over component batches.

    Returns:
        (L (N, K) in nats, CovarianceSums with (G, K, H, H) arrays, G distinct lengths, or None).
    """
    K = post.m1.shape[0]
    N = data.lengths.size
    G, H = data.unique_lengths.size, post.m1.shape[1]
    L = np.empty((N, K))
    sums = CovarianceSums(*(np.empty((G, K, H, H)) for _ in range(4))) if keep_covariances else None
    d1, dA, dB = parameters.bound_offsets(post)
    mu_term = parameters.mu_variance_offsets(post, hyper)  # (K, T): q(mu) variance term of L_nk
    n = data.lengths[:, None]

    def run(kb, ws):
        sl = slice(kb, min(K, kb + batch_size))
        model = parameters.expected_model(parameters.take(post, sl), parameters.take(hyper, sl))
        shared = shared_covariances(model, data.unique_lengths, merge_tol=tols[0], steady_tol=tols[1])
        out = None if m_out is None else m_out[sl]
        means = smoothed_means(model, shared, data.v, data.lengths, time_major=True, out=out, workspace=ws)
        L[:, sl] = means.loglik.T + d1[sl] + (n - 1) * dA[sl] + n * dB[sl] + mu_term[sl][:, data.lengths - 1].T
        if keep_covariances:
            sums.sum_cov[:, sl] = shared.sum_cov
            sums.sum_cross[:, sl] = shared.sum_cross
            sums.cov_first[:, sl] = shared.cov_first
            sums.cov_last[:, sl] = shared.F_end

    starts = list(range(0, K, batch_size))
    run_interleaved(lambda i, ws: run(starts[i], ws), len(starts), n_threads, workspace, "thread")
    return L, sums


def lower_bound(L, r, post, hyper, gamma, K0, priors) -> float:
    """F of docs/math.md §7 with q(h) optimal (L (N, K) from :func:`e_step`, r (N, K) q(z)); in nats."""
    return bound_terms(L, r, post, hyper, gamma, K0, priors)["total"]


def bound_terms(L, r, post, hyper, gamma, K0, priors) -> dict:
    """The terms of F (:func:`lower_bound`), to tell what a partition's F is made of
    (``BayesianLGSSMMixture.bound_terms_``).

    ``data_fit`` is sum_nk q(z^n = k) L_nk: the expected log-likelihood under q(Theta), its parameter-uncertainty
    offsets (docs/math.md §4) included; ``parameter_kl`` is KL(q(Theta_k) || p(Theta_k)) per component;
    ``total`` = data_fit + assignment_prior + assignment_entropy - sum(parameter_kl). All in nats.
    """
    kl = np.atleast_1d(parameters.kl_parameters(post, hyper, priors))
    data_fit = float(np.sum(r * L))
    assignment_prior = float(assignments.expected_log_dirichlet(r, gamma, K0))
    assignment_entropy = float(np.sum(entr(r)))
    return dict(total=data_fit + assignment_prior + assignment_entropy - float(np.sum(kl)), data_fit=data_fit,
                parameter_kl=[float(x) for x in kl], assignment_prior=assignment_prior,
                assignment_entropy=assignment_entropy)


def initial_restart(data: SequenceData, settings: Settings, K: int, rng: np.random.Generator) -> RestartState:
    """A restart's starting point (docs/math.md §9.5): q(z) from ``settings.init_params``, then one q(Theta).

    Args:
        data: the packed sequences.
        settings: the fit's settings.
        K: the number of components K0.
        rng: the restart's own generator (its only source of randomness).
    """
    H = settings.hidden_dim
    T = data.v.shape[0]
    r = initial_responsibilities(data, K, settings.init_params, rng)
    m0, sums0 = delay_embedding_moments(data, H)
    sums0 = CovarianceSums(*(np.broadcast_to(x, (x.shape[0], K, H, H)) for x in sums0))
    hyper = parameters.initial_hyperparameters(K, T, H, settings.priors, settings.mu_precision)
    hyper = hyper._replace(omega=np.full(K, settings.initial_mean_precision))
    beta = likelihood_power(data.lengths, settings.evidence_frames, settings.power)
    stats = sufficient_statistics(r * beta[:, None], m0, data, sums0, m_shared=True)
    post = parameters.update_parameters(stats, hyper, settings.priors)
    return RestartState(r=r, post=post, hyper=hyper, gamma=settings.concentration, K0=K, components=np.arange(K))


def run_restart(data: SequenceData, settings: Settings, state: RestartState, max_iter: int,
                progress=None) -> RestartState:
    """VB iterations from ``state`` (docs/math.md §2 outer iteration); returns the final restart and its history.

    Two phases: up to ``max_iter`` rounds with the chosen ``mu_mode`` (which selects the templates), then, unless
    that mode is already ``"free"``, up to ``mu_refine_iter`` rounds with mu_t as free type-II ML estimates (the
    paper's model) so that each template reproduces its members' mean trajectory. Pruned components are gone by
    then, so the refinement cannot split clusters; from ``"zero"`` the switch leaves F unchanged (mu is merely
    unfrozen), from ``"bayes"`` F is re-evaluated without q(mu)'s terms (recorded in ``phase_switches``). With
    ``merge_moves`` > 0 the merge moves of :mod:`balero.learn.merges` run at the end of the first phase.

    Args:
        data: the packed sequences.
        settings: the fit's settings.
        state: where to start; its ``n_iter`` counts rounds already done (it holds lambda's burn-in).
        max_iter: rounds of the first phase.
        progress: optional tqdm bar, updated after every E-step.

    Returns:
        The restart after the run: ``lower_bounds`` holds this run's bounds only and ``n_iter`` counts every
        round since initialisation.
    """
    priors = settings.priors
    r, post, hyper, gamma, K0 = state.r, state.post, state.hyper, state.gamma, state.K0
    components = state.components
    it0 = state.n_iter  # rounds already done (warm start)
    T, N, _ = data.v.shape
    H = post.m1.shape[1]
    workspace = _WORKSPACE  # scratch memory reused by every iteration and restart of this process
    m_all = smoother_buffer(workspace, "m_all", (r.shape[1], T, N, H))
    budgets = [max_iter]
    if settings.mu_refine_iter > 0 and priors.mu_mode != "free":
        budgets.append(settings.mu_refine_iter)
    bounds, decreases, prune_marks, switches, kept_merges = [], [], [], [], []
    merge_trials = 0
    converged = False
    n_iter = rounds = phase = 0
    after_z = None
    # docs/math.md §15: every L below is the coarsened beta_n L_nk, so q(z), F and the merge scores see the
    # tempered likelihood, and q(Theta) the beta-weighted statistics
    beta = likelihood_power(data.lengths, settings.evidence_frames, settings.power)[:, None]

    def smooth(post, hyper, K):
        n_threads = settings.n_threads if K * T * N * H >= THREAD_MIN_WORK else 1
        L, sums = e_step(
            data, post, hyper, settings.component_batch_size, (settings.merge_tol, settings.steady_state_tol),
            m_all[:K], workspace=workspace, n_threads=n_threads,
        )
        return L * beta, sums, n_threads

    while True:
        K = r.shape[1]
        L, sums, n_threads = smooth(post, hyper, K)
        F = lower_bound(L, r, post, hyper, gamma, K0, priors)
        if bounds and F < bounds[-1] - MONOTONE_RTOL * abs(F) and (len(bounds) - 1) not in prune_marks:
            step = "q(z) sweep" if after_z is not None and after_z < bounds[-1] - MONOTONE_RTOL * abs(F) else (
                "q(Theta)/hyperparameter updates"
            )
            decreases.append(dict(iteration=len(bounds), decrease=bounds[-1] - F, step=step))
            logger.info("bound decreased by %.3g at iteration %d (%s)", bounds[-1] - F, len(bounds), step)
        bounds.append(F)
        if progress is not None:
            progress.update(1)
            progress.set_postfix(bound=f"{F:.6g}", templates=K, phase=phase + 1)
        # docs/math.md §9.5: the next q(z) sweep is held while fewer than hold_assignments rounds are done, and a
        # restart does not stop on tol before a free sweep has followed the held ones
        held_start = priors.mu_mode != "free" and not (
            isinstance(settings.init_params, str) and settings.init_params == "random")
        holding = held_start and it0 + n_iter < settings.hold_assignments
        settled = not held_start or it0 + n_iter > settings.hold_assignments
        met_tol = rounds > 0 and abs(F - bounds[-2]) <= settings.tol * abs(F) and settled
        if met_tol or rounds == budgets[phase]:
            if phase == 0:
                converged = met_tol
                if settings.merge_moves > 0 and K > 1:
                    incumbent = RestartState(r=r, post=post, hyper=hyper, gamma=gamma, K0=K0, components=components,
                                             n_iter=it0 + n_iter, L=L, lower_bounds=list(bounds))
                    final, accepted, trials = merges.merge_moves(data, settings, incumbent, run_restart)
                    merge_trials += trials
                    if accepted:
                        r, post, hyper, gamma = final.r, final.post, final.hyper, final.gamma
                        components = final.components
                        n_iter += sum(m["rounds"] for m in accepted)
                        K = r.shape[1]
                    # the trial runs reused this process's scratch memory (the smoothed means): redo the E-step of
                    # the restart we go on from (deterministic: without a kept merge, L and F come out unchanged)
                    L, sums, n_threads = smooth(post, hyper, K)
                    if accepted:
                        F = lower_bound(L, r, post, hyper, gamma, K0, priors)
                        for m in accepted:
                            m["iteration"] = len(bounds)
                        kept_merges.extend(accepted)
                        bounds.append(F)
                        if progress is not None:
                            progress.set_postfix(bound=f"{F:.6g}", templates=K, phase=1, merges=len(kept_merges))
            if phase + 1 == len(budgets):
                break
            # switch to free mu: drop q(mu)'s variance term from L (the means do not depend on it), re-evaluate F
            phase, rounds = phase + 1, 0
            L = L - beta * parameters.mu_variance_offsets(post, hyper)[:, data.lengths - 1].T
            priors = priors._replace(mu_mode="free")
            hyper = hyper._replace(mu_var=np.zeros_like(hyper.mu_var))
            F = lower_bound(L, r, post, hyper, gamma, K0, priors)
            switches.append(len(bounds))
            bounds.append(F)
        n_iter += 1
        rounds += 1
        # docs/math.md §5: sequential q(z) sweep; docs/math.md §9.5: held at a k-means or label start for the first
        # rounds, so that every starting component first fits its own cluster (skipping a coordinate keeps the ascent)
        if not holding:
            r = assignments.update_responsibilities(L, r, gamma, K0, settings.assignment_update).r
        after_z = lower_bound(L, r, post, hyper, gamma, K0, priors)
        # docs/math.md §8: prune dead components
        keep = np.nonzero(r.sum(axis=0) >= DEAD_COMPONENT_MASS)[0]
        if keep.size < K:
            prune_marks.append(len(bounds) - 1)
            r = r[:, keep] / r[:, keep].sum(axis=1, keepdims=True)
            for new, old in enumerate(keep):
                if new != old:
                    m_all[new] = m_all[old]
            sums = CovarianceSums(*(x[:, keep] for x in sums))
            post, hyper = parameters.take(post, keep), parameters.take(hyper, keep)
            components = components[keep]
        # docs/math.md §3 then §6: q(Theta), ARD, omega, mu, gamma
        stats = sufficient_statistics(r * beta, m_all, data, sums, workspace=workspace, n_threads=n_threads)
        post = parameters.update_parameters(stats, hyper, priors)
        if settings.learn_ard:
            hyper = parameters.update_ard(post, hyper)
        if settings.learn_initial_mean_precision:
            hyper = parameters.update_omega(post, hyper)
        # lambda is held at its starting value for the first mu_burn_in rounds (still an ascent: q(mu) is updated)
        burn = priors._replace(learn_mu_precision=False) if it0 + n_iter <= settings.mu_burn_in else priors
        hyper = parameters.update_mu(stats, post, hyper, burn)
        if settings.learn_concentration:
            gamma = assignments.update_concentration(r, gamma, K0)
    return RestartState(
        r=r, post=post, hyper=hyper, gamma=gamma, K0=K0, components=components, n_iter=it0 + n_iter, L=L,
        lower_bounds=bounds, converged=converged, decreases=decreases, prune_iterations=prune_marks,
        phase_switches=switches, selection_bound=bounds[switches[0] - 1] if switches else bounds[-1],
        merges=kept_merges, merge_trials=merge_trials,
        bound_terms=bound_terms(L, r, post, hyper, gamma, K0, priors),
        seed=state.seed, seconds=state.seconds,
    )


def seeded_restart(data_arrays: tuple, settings: Settings, K: int, seed: int, show: bool = False) -> RestartState:
    """One whole restart: initialise from ``seed`` and iterate (module-level so that worker processes can run it).

    Args:
        data_arrays: (v, lengths) of :func:`balero.learn.statistics.make_sequence_data` (cheap to pickle).
        settings: the restart's settings.
        K: K0.
        seed: seeds the restart's own ``np.random.Generator``.
        show: whether to show a progress bar.
    """
    start = time.perf_counter()
    data = make_sequence_data(*data_arrays)
    rng = np.random.default_rng(seed)
    state = initial_restart(data, settings, K, rng)
    progress = None
    if show:
        from tqdm.auto import tqdm

        progress = tqdm(total=settings.max_iter + 1, desc=f"K0={K} seed={seed % 10**6}", leave=False)
    try:
        out = run_restart(data, settings, state, settings.max_iter, progress)
    finally:
        if progress is not None:
            progress.close()
    return out._replace(seed=seed, seconds=time.perf_counter() - start)


def refine_restart(data: SequenceData, settings: Settings, res: RestartState, progress=None) -> RestartState:
    """The free-mu_t phase of :func:`run_restart` for a restart that ran only its template selection.

    Restarts are compared by the bound at the end of template selection, so the refinement matters only for the
    kept one (docs/math.md §9.6): a fit runs the restarts with ``mu_refine_iter=0`` and refines the kept one here.
    The restart goes on from ``res`` (one E-step is redone, in this process, to rebuild the smoothed means), and
    the histories are joined as if one :func:`run_restart` had done both phases: ``res``'s last bound is
    re-evaluated first and dropped, later indices move by ``res``'s length. Equal to the single run up to rounding.
    """
    start = time.perf_counter()
    state = RestartState(r=res.r, post=res.post, hyper=res.hyper, gamma=res.gamma, K0=res.K0,
                         components=res.components, n_iter=res.n_iter)
    out = run_restart(data, settings._replace(merge_moves=0), state, 0, progress)
    shift = len(res.lower_bounds) - 1
    return out._replace(
        lower_bounds=res.lower_bounds + out.lower_bounds[1:],
        converged=res.converged,
        decreases=res.decreases + [dict(d, iteration=d["iteration"] + shift) for d in out.decreases],
        prune_iterations=res.prune_iterations + [i + shift for i in out.prune_iterations],
        phase_switches=[i + shift for i in out.phase_switches],
        selection_bound=res.selection_bound,
        merges=res.merges,
        merge_trials=res.merge_trials,
        seed=res.seed,
        seconds=res.seconds + time.perf_counter() - start,
    )
