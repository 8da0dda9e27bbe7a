"""The estimator: a variational-Bayes Dirichlet mixture of Bayesian LGSSMs ([CKP08] §2, docs/math.md).

Notation: N sequences, K components (K0 at the start of a restart), T the longest length, H hidden, V observed;
``r`` (N, K) is q(z^n = k); ``L`` (N, K) the per-sequence, per-component bounds L_nk.
"""

from __future__ import annotations

import logging
import numbers
import os
import time
import warnings

import numpy as np
from scipy.special import entr, logsumexp

from balero.learn import assignments, parameters
from balero.learn.data import (
    Standardisation,
    check_sample_request,
    fit_standardisation,
    pack_sequences,
    validate_sequences,
)
from balero.learn.initialization import delay_embedding_moments, initial_responsibilities
from balero.learn.parameters import Priors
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
# because first-touch page faults on fresh large arrays cost more than the arithmetic here; fit() empties it.
_WORKSPACE: dict = {}


class ConvergenceWarning(UserWarning):
    """A restart stopped at ``max_iter`` before the relative bound change fell below ``tol``."""


def _as_int(name, value, minimum):
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _as_float(name, value, minimum, strict=True):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(x) or (x <= minimum if strict else x < minimum):
        raise ValueError(f"{name} must be a finite number {'>' if strict else '>='} {minimum}, got {value!r}")
    return x


def _init_setting(value):
    """``init_params`` validated: one of the method names, or (N,) integer labels as an int64 array."""
    if isinstance(value, str):
        if value not in ("mixed", "kmeans", "random"):
            raise ValueError(f"init_params must be 'mixed', 'kmeans', 'random' or an array of labels, got {value!r}")
        return value
    try:
        labels = np.asarray(value)
    except Exception:  # noqa: BLE001 - anything numpy cannot read is a bad argument
        labels = None
    if labels is None or labels.ndim != 1 or labels.size == 0 or labels.dtype.kind not in "iu":
        got = f"an array of shape {labels.shape} and dtype {labels.dtype}" if labels is not None else repr(value)
        raise ValueError("init_params must be 'mixed', 'kmeans', 'random' or a 1-D array of integer labels (one "
                         f"per sequence), got {got}")
    if labels.min() < 0:
        raise ValueError("init_params labels must be integers >= 0")
    return labels.astype(np.int64)


def _choice(name, value, allowed):
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(repr(a) for a in allowed)}, got {value!r}")
    return value


def _settings(est) -> dict:
    """Validated, picklable settings of one fit (shared by every restart)."""
    init_params = _init_setting(est.init_params)
    if est.assignment_update not in ("exact", "second_order"):
        raise ValueError(f"assignment_update must be 'exact' or 'second_order', got {est.assignment_update!r}")
    if est.mu_mode not in ("free", "bayes", "zero"):
        raise ValueError(f"mu_mode must be 'free', 'bayes' or 'zero', got {est.mu_mode!r}")
    pairs = {}
    for name in ("hidden_noise_prior", "obs_noise_prior", "initial_noise_prior"):
        val = getattr(est, name)
        if np.shape(val) != (2,):
            raise ValueError(f"{name} must be a (shape, rate) pair, got {val!r}")
        pairs[name] = tuple(_as_float(f"{name}[{i}]", x, 0.0) for i, x in enumerate(val))
    return dict(
        hidden_dim=_as_int("hidden_dim", est.hidden_dim, 1),
        max_iter=_as_int("max_iter", est.max_iter, 1),
        tol=_as_float("tol", est.tol, 0.0, strict=False),
        init_params=init_params,
        assignment_update=est.assignment_update,
        priors=Priors(
            a_H=pairs["hidden_noise_prior"][0],
            b_H=pairs["hidden_noise_prior"][1],
            a_V=pairs["obs_noise_prior"][0],
            b_V=pairs["obs_noise_prior"][1],
            a_1=pairs["initial_noise_prior"][0],
            b_1=pairs["initial_noise_prior"][1],
            mu_mode=est.mu_mode,
            learn_mu_precision=bool(est.learn_mu_precision),
        ),
        mu_precision=_as_float("mu_precision", est.mu_precision, 0.0),
        mu_burn_in=_as_int("mu_burn_in", est.mu_burn_in, 0),
        mu_refine_iter=_as_int("mu_refine_iter", est.mu_refine_iter, 0),
        initial_mean_precision=_as_float("initial_mean_precision", est.initial_mean_precision, 0.0),
        learn_initial_mean_precision=bool(est.learn_initial_mean_precision),
        concentration=_as_float("concentration", est.concentration, 0.0),
        learn_concentration=bool(est.learn_concentration),
        learn_ard=bool(est.learn_ard),
        n_threads=FIT_THREADS,
        refine_restarts=_choice("refine_restarts", est.refine_restarts, ("kept", "all")),
        component_batch_size=_as_int("component_batch_size", est.component_batch_size, 1),
        merge_moves=_as_int("merge_moves", est.merge_moves, 0),
        merge_iter=_as_int("merge_iter", est.merge_iter, 1),
        merge_tol=_as_float("merge_tol", est.merge_tol, 0.0, strict=False),
        steady_state_tol=_as_float("steady_state_tol", est.steady_state_tol, 0.0, strict=False),
    )


# ---------------------------------------------------------------------------------------------------------------
# One restart: pure functions of (data, settings, rng), so that restarts can run in worker processes.


def _e_step(
    data: SequenceData,
    post,
    hyper,
    batch_size,
    tols,
    m_out=None,
    keep_covariances=True,
    workspace=None,
    n_threads=1,
):
    """q(h | z = k) for all components (docs/math.md §4, §9), batched over components and sequences.

    Component batches can run in ``n_threads`` threads (numpy releases the GIL in its GEMMs); fit() uses
    :data:`FIT_THREADS` for sequential restarts and one thread per worker process with ``n_jobs``. Results do not
    depend on the number of threads.

    Returns:
        (L (N, K), CovarianceSums or None).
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


def _bound(L, r, post, hyper, gamma, K0, priors) -> float:
    """F of docs/math.md §7 with q(h) optimal (L from the filter form)."""
    return _bound_terms(L, r, post, hyper, gamma, K0, priors)["total"]


def _bound_terms(L, r, post, hyper, gamma, K0, priors) -> dict:
    """The terms of F (:func:`_bound`), to tell what a partition's F is made of (``BayesianLGSSMMixture.bound_terms_``).

    ``data_fit`` is sum_nk q(z^n = k) L_nk: the expected log-likelihood under q(Theta), its parameter-uncertainty
    offsets (docs/math.md §4) included; ``parameter_kl`` is KL(q(Theta_k) || p(Theta_k)) per component.
    """
    kl = np.atleast_1d(parameters.kl_parameters(post, hyper, priors))
    data_fit = float(np.sum(r * L))
    assignment_prior = float(assignments.expected_log_dirichlet(r, gamma, K0))
    assignment_entropy = float(np.sum(entr(r)))
    return dict(total=data_fit + assignment_prior + assignment_entropy - float(np.sum(kl)), data_fit=data_fit,
                parameter_kl=[float(x) for x in kl], assignment_prior=assignment_prior,
                assignment_entropy=assignment_entropy)


def _initial_state(data: SequenceData, settings: dict, K: int, rng: np.random.Generator) -> dict:
    H = settings["hidden_dim"]
    T = data.v.shape[0]
    r = initial_responsibilities(data, K, settings["init_params"], rng)
    m0, sums0 = delay_embedding_moments(data, H)
    sums0 = CovarianceSums(*(np.broadcast_to(x, (x.shape[0], K, H, H)) for x in sums0))
    hyper = parameters.initial_hyperparameters(K, T, H, settings["priors"], settings["mu_precision"])
    hyper = hyper._replace(omega=np.full(K, settings["initial_mean_precision"]))
    stats = sufficient_statistics(r, m0, data, sums0, m_shared=True)
    post = parameters.update_parameters(stats, hyper, settings["priors"])
    return dict(r=r, post=post, hyper=hyper, gamma=settings["concentration"], K0=K, components=np.arange(K))


def _run(data: SequenceData, settings: dict, state: dict, max_iter: int, progress=None) -> dict:
    """VB iterations from ``state`` (docs/math.md §2 outer iteration); returns the final state and its history.

    Two phases: up to ``max_iter`` rounds with the chosen ``mu_mode`` (which selects the templates), then, unless
    that mode is already ``"free"``, up to ``mu_refine_iter`` rounds with mu_t as free type-II ML estimates (the
    paper's model) so that each template reproduces its members' mean trajectory. Pruned components are gone by
    then, so the refinement cannot split clusters; from ``"zero"`` the switch leaves F unchanged (mu is merely
    unfrozen), from ``"bayes"`` F is re-evaluated without q(mu)'s terms (recorded in ``phase_switches``).
    """
    priors = settings["priors"]
    r, post, hyper, gamma, K0 = state["r"], state["post"], state["hyper"], state["gamma"], state["K0"]
    components = state["components"]
    state_it0 = state.get("n_iter", 0)  # rounds already done (warm start)
    T, N, _ = data.v.shape
    H = post.m1.shape[1]
    workspace = _WORKSPACE  # scratch memory reused by every iteration and restart of this process
    m_all = smoother_buffer(workspace, "m_all", (r.shape[1], T, N, H))
    budgets = [max_iter]
    if settings["mu_refine_iter"] > 0 and priors.mu_mode != "free":
        budgets.append(settings["mu_refine_iter"])
    bounds, decreases, prune_marks, switches, merges = [], [], [], [], []
    merge_trials = 0
    converged = False
    n_iter = rounds = phase = 0
    after_z = None

    def e_step(post, hyper, K):
        n_threads = settings.get("n_threads", 1) if K * T * N * H >= THREAD_MIN_WORK else 1
        L, sums = _e_step(
            data, post, hyper, settings["component_batch_size"], (settings["merge_tol"], settings["steady_state_tol"]),
            m_all[:K], workspace=workspace, n_threads=n_threads,
        )
        return L, sums, n_threads

    while True:
        K = r.shape[1]
        L, sums, n_threads = e_step(post, hyper, K)
        F = _bound(L, r, post, hyper, gamma, K0, priors)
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
        met_tol = rounds > 0 and abs(F - bounds[-2]) <= settings["tol"] * abs(F)
        if met_tol or rounds == budgets[phase]:
            if phase == 0:
                converged = met_tol
                if settings.get("merge_moves", 0) > 0 and K > 1:
                    incumbent = dict(r=r, post=post, hyper=hyper, gamma=gamma, K0=K0, components=components, L=L,
                                     lower_bound=F, n_iter=state_it0 + n_iter)
                    final, accepted, trials = _merge_moves(data, settings, incumbent)
                    merge_trials += trials
                    if accepted:
                        r, post, hyper, gamma, components = (final[x] for x in ("r", "post", "hyper", "gamma", "components"))
                        n_iter += sum(m["rounds"] for m in accepted)
                        K = r.shape[1]
                    # the trial runs reused this process's scratch memory (the smoothed means): redo the E-step of
                    # the state we go on from (deterministic: without a kept merge, L and F come out unchanged)
                    L, sums, n_threads = e_step(post, hyper, K)
                    if accepted:
                        F = _bound(L, r, post, hyper, gamma, K0, priors)
                        for m in accepted:
                            m["iteration"] = len(bounds)
                        merges.extend(accepted)
                        bounds.append(F)
                        if progress is not None:
                            progress.set_postfix(bound=f"{F:.6g}", templates=K, phase=1, merges=len(merges))
            if phase + 1 == len(budgets):
                break
            # switch to free mu: drop q(mu)'s variance term from L (the means do not depend on it), re-evaluate F
            phase, rounds = phase + 1, 0
            L = L - parameters.mu_variance_offsets(post, hyper)[:, data.lengths - 1].T
            priors = priors._replace(mu_mode="free")
            hyper = hyper._replace(mu_var=np.zeros_like(hyper.mu_var))
            F = _bound(L, r, post, hyper, gamma, K0, priors)
            switches.append(len(bounds))
            bounds.append(F)
        n_iter += 1
        rounds += 1
        # docs/math.md §5: sequential q(z) sweep
        r = assignments.update_responsibilities(L, r, gamma, K0, settings["assignment_update"]).r
        after_z = _bound(L, r, post, hyper, gamma, K0, priors)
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
        stats = sufficient_statistics(r, m_all, data, sums, workspace=workspace, n_threads=n_threads)
        post = parameters.update_parameters(stats, hyper, priors)
        if settings["learn_ard"]:
            hyper = parameters.update_ard(post, hyper)
        if settings["learn_initial_mean_precision"]:
            hyper = parameters.update_omega(post, hyper)
        # lambda is held at its starting value for the first mu_burn_in rounds (still an ascent: q(mu) is updated)
        burn = priors._replace(learn_mu_precision=False) if state_it0 + n_iter <= settings["mu_burn_in"] else priors
        hyper = parameters.update_mu(stats, post, hyper, burn)
        if settings["learn_concentration"]:
            gamma = assignments.update_concentration(r, gamma, K0)
    return dict(
        r=r, post=post, hyper=hyper, gamma=gamma, K0=K0, components=components, L=L, lower_bound=bounds[-1],
        lower_bounds=bounds, n_iter=n_iter, converged=converged, decreases=decreases, prune_iterations=prune_marks,
        phase_switches=switches, selection_bound=bounds[switches[0] - 1] if switches else bounds[-1],
        merges=merges, merge_trials=merge_trials, bound_terms=_bound_terms(L, r, post, hyper, gamma, K0, priors),
    )


MERGE_MIN_GAIN = 1e-9  # relative: a merge must raise F by more than rounding to be kept


def _merge_candidates(L: np.ndarray, r: np.ndarray, n: int) -> list[tuple[int, int]]:
    """The ``n`` most promising merges (keep k, absorb l), most promising first.

    A merge of l into k is promising when l's members lose little log-likelihood under k: the score is the
    responsibility-weighted mean of L[n, k] - L[n, l] over l's members (L from the last E-step), and each
    unordered pair is tried in its better direction only.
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


def _merge_moves(data: SequenceData, settings: dict, incumbent: dict) -> tuple[dict, list, int]:
    """Merge moves at the end of the template-selection phase (docs/math.md §14; see the class docstring).

    VB ascends F locally, and a true cluster can end up split over two components that no single update
    joins (seen on the shipped demonstrations: one style alone is best fitted by one template, yet restarts from
    several components keep it as two or three). Each round takes the ``merge_moves`` most promising pairs
    (:func:`_merge_candidates`); for each, one component absorbs the other's responsibilities and parameters are
    re-estimated by up to ``merge_iter`` VB rounds. The incumbent, unmerged, is given the same rounds, so that
    a candidate is judged by its merge and not by the extra rounds (an unconverged incumbent still gains from
    them); the first candidate whose bound beats the continued incumbent's is kept and a new round starts. When
    none does, the incumbent is returned as it was (not continued), so a fit without kept merges is the fit
    without merge moves. The model and its bound are unchanged: a merge is kept only when it raises F.

    Returns:
        (the final state, the accepted merges, the number of candidates tried).
    """
    trial_settings = dict(settings, mu_refine_iter=0, merge_moves=0)
    accepted, trials = [], 0
    def state_of(inc, stay=None):
        stay = np.arange(inc["r"].shape[1]) if stay is None else stay
        return dict(r=inc["r"][:, stay], post=parameters.take(inc["post"], stay),
                    hyper=parameters.take(inc["hyper"], stay), gamma=inc["gamma"], K0=inc["K0"],
                    components=np.asarray(inc["components"])[stay], n_iter=inc["n_iter"])

    while incumbent["r"].shape[1] > 1:
        control = _run(data, trial_settings, state_of(incumbent), settings["merge_iter"])["lower_bound"]
        for keep, absorb in _merge_candidates(incumbent["L"], incumbent["r"], settings["merge_moves"]):
            trials += 1
            r = incumbent["r"].copy()
            r[:, keep] += r[:, absorb]
            state = state_of(dict(incumbent, r=r), np.delete(np.arange(r.shape[1]), absorb))
            out = _run(data, trial_settings, state, settings["merge_iter"])
            before = incumbent["lower_bound"]
            if out["lower_bound"] > control + MERGE_MIN_GAIN * abs(control):
                accepted.append(dict(kept=int(incumbent["components"][keep]),
                                     absorbed=int(incumbent["components"][absorb]), bound_before=float(before),
                                     bound_unmerged=float(control), bound_after=float(out["lower_bound"]),
                                     rounds=int(out["n_iter"]), n_templates=int(out["r"].shape[1])))
                logger.info("merge kept: component %d absorbed %d, F %.6g -> %.6g", accepted[-1]["kept"],
                            accepted[-1]["absorbed"], before, out["lower_bound"])
                incumbent = dict(out, n_iter=incumbent["n_iter"] + out["n_iter"])
                break
        else:
            break
    return incumbent, accepted, trials


def _restart(args) -> dict:
    """One restart: initialise from ``seed`` and iterate (module-level so that worker processes can run it)."""
    data_arrays, settings, K, seed, show = args
    start = time.perf_counter()
    data = make_sequence_data(*data_arrays)
    rng = np.random.default_rng(seed)
    state = _initial_state(data, settings, K, rng)
    progress = None
    if show:
        from tqdm.auto import tqdm

        progress = tqdm(total=settings["max_iter"] + 1, desc=f"K0={K} seed={seed % 10**6}", leave=False)
    try:
        out = _run(data, settings, state, settings["max_iter"], progress)
    finally:
        if progress is not None:
            progress.close()
    out["seed"] = seed
    out["seconds"] = time.perf_counter() - start
    return out


def _refine(data: SequenceData, settings: dict, res: dict, progress=None) -> dict:
    """The free-mu_t phase of :func:`_run` for a restart that ran only its template selection.

    Restarts are compared by the bound at the end of template selection, so the refinement matters only for the
    kept one: ``fit`` runs the restarts with ``mu_refine_iter=0`` and refines the kept one here. The state goes on
    from ``res`` (one E-step is redone, in this process, to rebuild the smoothed means), and the histories are
    joined as if one :func:`_run` had done both phases: ``res``'s last bound is re-evaluated first and dropped,
    later indices move by ``res``'s length. Equal to the single run up to rounding.
    """
    start = time.perf_counter()
    state = dict(r=res["r"], post=res["post"], hyper=res["hyper"], gamma=res["gamma"], K0=res["K0"],
                 components=res["components"], n_iter=res["n_iter"])
    out = _run(data, dict(settings, merge_moves=0), state, 0, progress)
    shift = len(res["lower_bounds"]) - 1
    return dict(
        out,
        lower_bounds=res["lower_bounds"] + out["lower_bounds"][1:],
        n_iter=res["n_iter"] + out["n_iter"],
        converged=res["converged"],
        decreases=res["decreases"] + [dict(d, iteration=d["iteration"] + shift) for d in out["decreases"]],
        prune_iterations=res["prune_iterations"] + [i + shift for i in out["prune_iterations"]],
        phase_switches=[i + shift for i in out["phase_switches"]],
        selection_bound=res["selection_bound"],
        merges=res["merges"],
        merge_trials=res["merge_trials"],
        seed=res["seed"],
        seconds=res["seconds"] + time.perf_counter() - start,
    )


def _n_components_list(value) -> list[int]:
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        values = [value]
    else:
        try:
            values = list(value)
        except TypeError:
            raise ValueError(f"n_components must be an int or a sequence of ints, got {value!r}") from None
        if not values:
            raise ValueError("n_components is an empty sequence")
    return [_as_int("n_components", v, 1) for v in values]


def _check_init_labels(labels: np.ndarray, n_sequences: int, Ks: list[int]) -> None:
    if labels.size != n_sequences:
        raise ValueError(f"init_params has {labels.size} labels, expected {n_sequences} (one per sequence)")
    if labels.max() >= min(Ks):
        raise ValueError(f"init_params labels go up to {labels.max()}, but n_components={min(Ks)} has only "
                         f"{min(Ks)} components (labels must be < n_components)")


def _seed_sequence(random_state) -> np.random.SeedSequence:
    if random_state is None:
        return np.random.SeedSequence()
    if isinstance(random_state, np.random.Generator):
        return np.random.SeedSequence(int(random_state.integers(2**63)))
    if isinstance(random_state, numbers.Integral) and not isinstance(random_state, bool) and random_state >= 0:
        return np.random.SeedSequence(int(random_state))
    raise ValueError(f"random_state must be None, a non-negative int or a numpy Generator, got {random_state!r}")


# ---------------------------------------------------------------------------------------------------------------


class BayesianLGSSMMixture:
    """Variational-Bayes Dirichlet mixture of Bayesian linear Gaussian state-space models.

    Each component (a motion template) is the LGSSM h_1 ~ N(mu_1, Sigma), h_t = A h_{t-1} + N(mu_t, Sigma_H),
    v_t = B h_t + N(0, Sigma_V) with ARD priors on A and B; components are mixed under a collapsed symmetric
    Dirichlet and surplus ones die during fitting ([CKP08] §2; docs/math.md). Observations are standardised per
    dimension; everything returned (``sample``) is in the original units.

    Args:
        n_components: initial number of components K0, or a sequence of values each restarted ``n_init`` times
            ([CKP08] used 20 to 50). Default 20.
        hidden_dim: H, the hidden dimension. Default 35.
        max_iter: maximum VB iterations per restart. Default 300.
        tol: stop when |Delta F| <= tol |F|. Default 1e-6.
        n_init: restarts per value of ``n_components``; the restart with the highest final bound is kept.
        init_params: ``"kmeans"`` (k-means++ on trajectory and lag-covariance features), ``"random"``
            (Dirichlet(1) responsibilities) or ``"mixed"`` (the ``n_init`` restarts of each ``n_components``
            alternate the two, k-means first). Default ``"mixed"``: k-means starts can leave a cluster split in
            a local optimum that random starts avoid (and the bound then picks the right one). Or an (N,) array of
            integer labels < ``n_components``, one per sequence in the order given to ``fit`` (a previous
            clustering, or known classes): every restart then starts from q(z^n) with weight 0.999 on its label
            (``balero.learn.initialization.LABEL_INIT_WEIGHT``), and the bound decides from there. Comparing its
            bound with free restarts tells a search problem (the labels' fit has the higher bound) from a model
            one (``benchmarks/bound_vs_labels.py``).
        assignment_update: ``"exact"`` (Poisson-binomial expectation: an exact coordinate ascent, the bound never
            decreases) or ``"second_order"`` (the paper's expansion). Default ``"exact"``.
        mu_mode: treatment of the hidden-noise means mu_{2:T} (docs/math.md §12 risk): ``"zero"`` (mu_t = 0: the
            templates are autonomous LGSSMs started at mu_1), ``"free"`` (the paper's unpenalised type-II ML point
            estimates) or ``"bayes"`` (Gaussian prior N(0, I/lambda) and a Gaussian q(mu), so that each mu_t pays
            its Occam factor; see :mod:`balero.learn.parameters`). Default ``"zero"``, the only mode that found
            the true number of clusters in every recovery experiment: ``"free"`` splits clusters of plain LGSSM
            data (its best-bound restart had 5-6 templates for 3 true ones), ``"bayes"`` merged 9 Balero-like
            styles (T 400-600, V=14, H=35) into 3-4, where ``"zero"`` and ``"free"`` found all 9.
        mu_precision: starting lambda of ``mu_mode="bayes"`` (standardised hidden units). Default 1.0.
        learn_mu_precision: type-II ML for lambda. Default True.
        mu_burn_in: rounds during which lambda is held at ``mu_precision`` before it is learned. Default 20.
        mu_refine_iter: after the ``mu_mode`` phase, rounds with mu_t as free type-II ML estimates (the paper's
            model), so that noise-free template means follow their members' mean trajectory; 0 keeps the
            ``mu_mode`` model. The surplus components are pruned by then, so this cannot split clusters. Default
            50.
        refine_restarts: ``"kept"`` (default) refines only the restart kept, after the restarts, since they are
            compared by ``selection_bound_`` before the refinement (this saves the other restarts'
            ``mu_refine_iter`` rounds; the result equals refining all of them, up to rounding); ``"all"`` refines
            every restart, so that ``restarts_`` shows each one's bound after refinement too.
        hidden_noise_prior: (shape, rate) of the Gamma prior on each hidden-noise precision. Default (1e-3, 1e-3).
        obs_noise_prior: (shape, rate) for the observation-noise precisions. Default (1e-3, 1e-3).
        initial_noise_prior: (shape, rate) for the initial-state precisions. Default (1.0, 1.0).
        initial_mean_precision: omega, the prior precision scale of mu_1. Default 1.0.
        learn_initial_mean_precision: type-II ML for omega. Default False.
        concentration: starting Dirichlet concentration gamma. Default 1.0.
        learn_concentration: type-II ML for gamma (Minka's fixed point). Default True.
        learn_ard: type-II ML for the ARD precisions alpha, beta. Default True.
        component_batch_size: components smoothed together (memory ~ batch * T * N * H * 8 bytes a buffer).
            Default 8.
        merge_moves: merge moves at the end of the template-selection phase (docs/math.md §14; the model and its
            bound are unchanged): each round tries this many candidate pairs of templates, most promising first,
            merging one into the other and re-estimating for up to ``merge_iter`` rounds; a merge is kept only if
            it raises F, then a new round starts. VB otherwise keeps a true cluster split over two components when
            no single update joins them (docs/math.md §12: a related risk). 0 (the default) disables them: on the
            shipped demonstrations they merge distinct styles too (from 11 templates to 2, each merge raising F
            against the unmerged fit given the same rounds), so the bound of ``mu_mode="zero"`` templates does
            not prefer the styles there; see docs/bound-analysis.md.
        merge_iter: VB rounds given to each merge candidate. Default 20.
        merge_tol: relative tolerance for merging the backward covariance passes of different lengths (0: never
            merge, fully exact). Default 1e-13.
        steady_state_tol: relative tolerance under which the Riccati recursion is treated as converged and held
            constant (0: never, fully exact). At 1e-13 results equal the full recursion to rounding. Default 1e-13.
        random_state: None, an int or a ``np.random.Generator``; every restart's seed is spawned from it with
            ``np.random.SeedSequence``, so results do not depend on ``n_jobs``.
        warm_start: continue from the fitted state (same sequences) instead of restarting.
        verbose: 0 silent; 1 progress bars (bound and number of live templates).
        n_jobs: worker processes for the restarts (-1: all cores), each with one BLAS thread (joblib's loky
            processes, :mod:`balero.parallel`). Inside ``with joblib.parallel_config(backend="dask"):`` (or any
            other backend) the restarts run on that backend instead, whatever n_jobs is. Default 1.

    Attributes (after ``fit``; components are relabelled 0..n_templates_-1 by decreasing weight):
        n_templates_: number of surviving components.
        weights_: (n_templates_,) predictive mixture weights (R_k + g) / sum_j (R_j + g).
        lower_bound_, lower_bounds_, n_iter_, converged_: the kept restart's final bound, its bound after every
            E-step, its number of update rounds and whether it met ``tol``.
        active_components_: (n_templates_,) indices, among the kept restart's K0 initial components, of the
            survivors.
        restarts_: list of dicts (n_components, init, seed, lower_bound, selection_bound, n_templates, n_iter,
            converged, merges, merge_trials, seconds: its wall time, refined: whether it had the free-mu_t
            refinement), one per restart, in the order of ``n_components`` (with ``n_jobs`` > 1 the largest K0
            runs first). The kept restart has the highest ``selection_bound``, the bound at the end of the
            ``mu_mode`` phase (equal to ``lower_bound`` for a restart not refined).
        selection_bound_: that bound for the kept restart.
        responsibilities_: (N, n_templates_) q(z) of the training sequences.
        A_, B_: (n_templates_, H, H), (n_templates_, V, H) posterior means of A and B (standardised units).
        mu_: (n_templates_, T, H) hidden-noise means (``mu_[:, 0]`` unused); initial_mean_: (n_templates_, H).
        hidden_noise_precision_, obs_noise_precision_, initial_precision_: posterior means of the precisions.
        alpha_, beta_: ARD precisions; pruned_hidden_dims_: list of arrays of pruned hidden dimensions.
        spectral_radius_: (n_templates_,) spectral radius of each A_.
        gamma_: learned concentration; n_timesteps_: (n_templates_,) training length of each component (longest
            sequence assigned to it).
        mean_, scale_: (V,) the per-dimension standardisation.
        bound_decreases_: list of dicts (iteration, decrease, step) for any decrease of the bound (pruning
            steps excepted).
        prune_iterations_: indices i into lower_bounds_ after which an update round dropped dead components (the
            bound may move by their residual mass there, docs/math.md §8).
        phase_switches_: indices into lower_bounds_ of the bound re-evaluated when mu_t is unfrozen
            (``mu_refine_iter``); lower_bounds_ is non-decreasing within each phase.
        bound_terms_: what the final bound ``lower_bound_`` is made of, a dict: ``data_fit`` (sum over sequences
            and templates of q(z) times the expected log-likelihood under q(Theta), whose parameter-uncertainty
            offsets are included), ``parameter_kl`` (per template, KL of q(Theta_k) from its prior),
            ``assignment_prior`` (E log p(z) under the Dirichlet), ``assignment_entropy`` (of q(z)) and ``total``
            = data_fit + assignment_prior + assignment_entropy - sum(parameter_kl). ``benchmarks/bound_vs_labels.py``
            compares partitions by these terms. None for a model saved before it existed.
        merges_: the merge moves kept for the kept restart (``merge_moves``), each a dict with the merged
            components (``kept``, ``absorbed``, indices of the initial components), ``bound_before``,
            ``bound_unmerged`` (the incumbent given the same rounds), ``bound_after``, the VB ``rounds`` it took
            and ``iteration``: the index into lower_bounds_ of the bound after the merge stage (that of the last
            kept merge; lower_bounds_ only rises there).
    """

    _FORMAT_VERSION = 1

    def __init__(
        self,
        n_components=20,
        hidden_dim=35,
        *,
        max_iter=300,
        tol=1e-6,
        n_init=1,
        init_params="mixed",
        assignment_update="exact",
        mu_mode="zero",
        mu_precision=1.0,
        learn_mu_precision=True,
        mu_burn_in=20,
        mu_refine_iter=50,
        refine_restarts="kept",
        hidden_noise_prior=(1e-3, 1e-3),
        obs_noise_prior=(1e-3, 1e-3),
        initial_noise_prior=(1.0, 1.0),
        initial_mean_precision=1.0,
        learn_initial_mean_precision=False,
        concentration=1.0,
        learn_concentration=True,
        learn_ard=True,
        component_batch_size=8,
        merge_moves=0,
        merge_iter=20,
        merge_tol=1e-13,
        steady_state_tol=1e-13,
        random_state=None,
        warm_start=False,
        verbose=0,
        n_jobs=1,
    ):
        self.n_components = n_components
        self.hidden_dim = hidden_dim
        self.max_iter = max_iter
        self.tol = tol
        self.n_init = n_init
        self.init_params = init_params
        self.assignment_update = assignment_update
        self.mu_mode = mu_mode
        self.mu_precision = mu_precision
        self.learn_mu_precision = learn_mu_precision
        self.mu_burn_in = mu_burn_in
        self.mu_refine_iter = mu_refine_iter
        self.refine_restarts = refine_restarts
        self.hidden_noise_prior = hidden_noise_prior
        self.obs_noise_prior = obs_noise_prior
        self.initial_noise_prior = initial_noise_prior
        self.initial_mean_precision = initial_mean_precision
        self.learn_initial_mean_precision = learn_initial_mean_precision
        self.concentration = concentration
        self.learn_concentration = learn_concentration
        self.learn_ard = learn_ard
        self.component_batch_size = component_batch_size
        self.merge_moves = merge_moves
        self.merge_iter = merge_iter
        self.merge_tol = merge_tol
        self.steady_state_tol = steady_state_tol
        self.random_state = random_state
        self.warm_start = warm_start
        self.verbose = verbose
        self.n_jobs = n_jobs

    # -- sklearn plumbing ---------------------------------------------------------------------------------------

    def get_params(self, deep=True) -> dict:
        """The constructor arguments, as sklearn's ``get_params``."""
        import inspect

        names = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        return {name: getattr(self, name) for name in names}

    def set_params(self, **params):
        """Set constructor arguments; returns self."""
        valid = self.get_params()
        for key, value in params.items():
            if key not in valid:
                raise ValueError(f"invalid parameter {key!r} for BayesianLGSSMMixture")
            setattr(self, key, value)
        return self

    def __repr__(self):
        return f"BayesianLGSSMMixture(n_components={self.n_components!r}, hidden_dim={self.hidden_dim!r})"

    def _check_fitted(self):
        if not hasattr(self, "post_"):
            raise ValueError("this BayesianLGSSMMixture is not fitted yet: call fit first")

    # -- fitting -------------------------------------------------------------------------------------------------

    def fit(self, sequences):
        """Fit the mixture (all restarts) and keep the restart with the highest final bound.

        Args:
            sequences: a list of (n_timesteps_i, obs_dim) arrays (n_timesteps_i >= 2) or an
                (n_sequences, n_timesteps, obs_dim) array.

        Returns:
            self.

        Raises:
            ValueError: on bad input or parameters (the message names the problem).
        """
        seqs = validate_sequences(sequences)
        settings = _settings(self)
        n_init = _as_int("n_init", self.n_init, 1)
        n_jobs = -1 if self.n_jobs == -1 else _as_int("n_jobs", self.n_jobs, 1)
        Ks = _n_components_list(self.n_components)
        N = len(seqs)
        if self.warm_start and hasattr(self, "post_"):
            return self._fit_warm(seqs, settings)
        if max(Ks) > N:
            warnings.warn(
                f"n_components={max(Ks)} exceeds the number of sequences ({N}); using at most {N} components",
                UserWarning,
                stacklevel=2,
            )
            Ks = [min(K, N) for K in Ks]
        standardisation = fit_standardisation(seqs)
        data, order = pack_sequences(seqs, standardisation)
        jobs = [K for K in Ks for _ in range(n_init)]
        init = settings["init_params"]
        if isinstance(init, np.ndarray):
            _check_init_labels(init, N, Ks)
            # every restart starts from the given assignments (in the packed order); they differ only by K0
            inits, job_settings = ["labels"] * len(jobs), [dict(settings, init_params=init[order])] * len(jobs)
        else:
            # "mixed": the restarts of each n_components alternate k-means and random starts (k-means first)
            inits = [("kmeans" if i % 2 == 0 else "random") if init == "mixed" else init
                     for _ in Ks for i in range(n_init)]
            job_settings = [dict(settings, init_params=name) for name in inits]
        # Only the kept restart needs the free-mu_t refinement (restarts are compared before it), so with several
        # restarts it runs once, after the choice.
        refine_kept = (len(jobs) > 1 and settings["mu_refine_iter"] > 0 and settings["priors"].mu_mode != "free"
                       and settings["refine_restarts"] == "kept")
        if refine_kept:
            job_settings = [dict(st, mu_refine_iter=0) for st in job_settings]
        children = _seed_sequence(self.random_state).spawn(len(jobs))
        seeds = [int(c.generate_state(1, np.uint64)[0]) for c in children]
        data_arrays = (data.v, data.lengths)
        workers = min((os.cpu_count() or 1) if n_jobs == -1 else n_jobs, len(jobs))
        from balero.parallel import active_backend

        if workers <= 1 and not active_backend()[0]:  # inside joblib.parallel_config: on that backend
            show = self.verbose > 0
            results = [
                _restart((data_arrays, st, K, seed, show)) for st, K, seed in zip(job_settings, jobs, seeds)
            ]
        else:
            job_settings = [dict(st, n_threads=1) for st in job_settings]  # the workers share the cores
            results = self._parallel(data_arrays, job_settings, jobs, seeds, workers)
        # Restarts are compared by the bound of the mu_mode phase: the free-mu refinement favours restarts with more
        # templates (each gains from its own mean trajectory), the very docs/math.md §12 risk the mu_mode avoids.
        best = int(np.argmax([res["selection_bound"] for res in results]))
        if refine_kept:
            progress = None
            if self.verbose > 0:
                from tqdm.auto import tqdm

                # one bound re-evaluated, then one per round
                progress = tqdm(total=settings["mu_refine_iter"] + 1, desc="refining mu_t", leave=False)
            try:
                # the shared settings: the restart's own differ only in how it started and its thread count
                results[best] = _refine(data, settings, results[best], progress)
            finally:
                if progress is not None:
                    progress.close()
        self.restarts_ = [
            dict(
                n_components=K,
                init=init,
                seed=res["seed"],
                lower_bound=res["lower_bound"],
                selection_bound=res["selection_bound"],
                n_templates=int(res["r"].shape[1]),
                n_iter=res["n_iter"],
                converged=res["converged"],
                merges=len(res.get("merges", [])),
                merge_trials=int(res.get("merge_trials", 0)),
                seconds=float(res["seconds"]),
                refined=bool(res["phase_switches"]),
            )
            for K, init, res in zip(jobs, inits, results)
        ]
        for res in results:
            if not res["converged"]:
                warnings.warn(
                    f"a restart (n_components={res['K0']}) did not converge in max_iter={settings['max_iter']} "
                    "iterations; increase max_iter or tol",
                    ConvergenceWarning,
                    stacklevel=2,
                )
                break
        self._store(results[best], data, order, standardisation)
        _WORKSPACE.clear()
        return self

    def _parallel(self, data_arrays, job_settings, jobs, seeds, workers):
        # balero.parallel: ``workers`` loky processes (each limited to cores / workers BLAS threads), or the
        # active joblib backend (a Dask cluster). Largest K0 first: a restart's cost grows with its components, and
        # starting the long ones first keeps a worker from being left alone with one at the end (longest-processing-
        # time scheduling). Each restart depends only on its settings and seed, so the order changes no result.
        from balero.parallel import imap

        tasks = [(data_arrays, job_settings[i], jobs[i], seeds[i], False) for i in range(len(jobs))]
        longest_first = sorted(range(len(jobs)), key=lambda i: -jobs[i])
        results = [None] * len(jobs)
        bar = None
        if self.verbose > 0:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(tasks), desc="restarts")
        try:
            for i, res in imap(_restart, tasks, workers, order=longest_first):
                results[i] = res
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(bound=f"{res['lower_bound']:.6g}", templates=res["r"].shape[1])
        finally:
            if bar is not None:
                bar.close()
        return results

    def _fit_warm(self, seqs, settings):
        if len(seqs) != self.responsibilities_.shape[0] or seqs[0].shape[1] != self.mean_.size:
            raise ValueError(
                f"warm_start needs the same sequences as the previous fit ({self.responsibilities_.shape[0]} "
                f"sequences of {self.mean_.size} columns), got {len(seqs)} of {seqs[0].shape[1]}"
            )
        if getattr(self, "mu_refined_", False):  # the model already has free mu_t: continue in that model
            settings["priors"] = settings["priors"]._replace(mu_mode="free")
            settings["mu_refine_iter"] = 0
        standardisation = Standardisation(self.mean_, self.scale_)
        data, order = pack_sequences(seqs, standardisation)
        if data.v.shape[0] != self.mu_.shape[1]:
            raise ValueError("warm_start needs sequences of the same lengths as the previous fit")
        state = dict(
            n_iter=len(self.lower_bounds_) - 1,
            r=self.responsibilities_[order],
            post=self.post_,
            hyper=self.hyper_,
            gamma=self.gamma_,
            K0=self.K0_,
            components=self.active_components_,
        )
        progress = None
        if self.verbose > 0:
            from tqdm.auto import tqdm

            progress = tqdm(total=settings["max_iter"] + 1, desc="warm start", leave=False)
        res = _run(data, settings, state, settings["max_iter"], progress)
        _WORKSPACE.clear()
        if progress is not None:
            progress.close()
        res["seed"] = None
        prev = list(getattr(self, "lower_bounds_", []))
        self._store(res, data, order, standardisation)
        self.lower_bounds_ = prev + self.lower_bounds_
        return self

    def _store(self, res, data, order, standardisation):
        """Relabel the survivors by decreasing weight and set the fitted attributes."""
        r = res["r"]
        g = res["gamma"] / res["K0"]
        mass = r.sum(axis=0) + g
        relabel = np.argsort(-mass, kind="stable")
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        self.post_ = parameters.take(res["post"], relabel)
        self.hyper_ = parameters.take(res["hyper"], relabel)
        self.gamma_ = float(res["gamma"])
        self.K0_ = int(res["K0"])
        self.weights_ = mass[relabel] / mass.sum()
        self.responsibilities_ = r[:, relabel][inv]
        self.active_components_ = np.asarray(res["components"])[relabel]
        self.n_templates_ = int(r.shape[1])
        self.lower_bound_ = float(res["lower_bound"])
        self.selection_bound_ = float(res.get("selection_bound", res["lower_bound"]))
        self.lower_bounds_ = [float(x) for x in res["lower_bounds"]]
        self.n_iter_ = int(res["n_iter"])
        self.converged_ = bool(res["converged"])
        self.bound_decreases_ = list(res["decreases"])
        self.prune_iterations_ = list(res["prune_iterations"])
        self.phase_switches_ = list(res.get("phase_switches", []))
        self.merges_ = [dict(m) for m in res.get("merges", [])]
        terms = res.get("bound_terms")
        self.bound_terms_ = None if terms is None else {
            **terms, "parameter_kl": [terms["parameter_kl"][k] for k in relabel]}
        self.mu_refined_ = bool(self.phase_switches_) or self.mu_mode == "free" or bool(getattr(self, "mu_refined_", False))
        self.mean_, self.scale_ = standardisation.mean, standardisation.scale
        labels = np.argmax(self.responsibilities_, axis=1)
        lengths = data.lengths[inv]
        self.n_timesteps_ = np.array(
            [
                int(lengths[labels == k].max()) if np.any(labels == k) else int(lengths.max())
                for k in range(self.n_templates_)
            ]
        )

    # -- fitted summaries ----------------------------------------------------------------------------------------

    @property
    def A_(self):
        self._check_fitted()
        return self.post_.A

    @property
    def B_(self):
        self._check_fitted()
        return self.post_.B

    @property
    def mu_(self):
        self._check_fitted()
        return self.hyper_.mu

    @property
    def initial_mean_(self):
        self._check_fitted()
        return self.post_.m1

    @property
    def hidden_noise_precision_(self):
        self._check_fitted()
        return self.post_.a_H / self.post_.b_H

    @property
    def obs_noise_precision_(self):
        self._check_fitted()
        return self.post_.a_V / self.post_.b_V

    @property
    def initial_precision_(self):
        self._check_fitted()
        return self.post_.a_1 / self.post_.b_1

    @property
    def alpha_(self):
        self._check_fitted()
        return self.hyper_.alpha

    @property
    def beta_(self):
        self._check_fitted()
        return self.hyper_.beta

    @property
    def pruned_hidden_dims_(self):
        self._check_fitted()
        return parameters.pruned_hidden_dimensions(self.hyper_)

    @property
    def spectral_radius_(self):
        self._check_fitted()
        return np.max(np.abs(np.linalg.eigvals(self.post_.A)), axis=1)

    @property
    def obs_dim_(self):
        self._check_fitted()
        return self.mean_.size

    # -- inference on (new) sequences ---------------------------------------------------------------------------

    def _loglik(self, sequences):
        """L_nk (N, n_templates_) of sequences under the fitted q(Theta)."""
        self._check_fitted()
        seqs = validate_sequences(sequences, obs_dim=self.mean_.size, min_length=1)
        data, order = pack_sequences(seqs, Standardisation(self.mean_, self.scale_))
        hyper = self.hyper_
        T_new, T_mu = data.v.shape[0], hyper.mu.shape[1]
        if T_new > T_mu:
            warnings.warn(
                f"sequences longer than the training length ({T_new} > {T_mu} steps): mu_t = 0 beyond it",
                UserWarning,
                stacklevel=3,
            )
            mu = np.zeros((hyper.mu.shape[0], T_new, hyper.mu.shape[2]))
            mu_var = np.zeros_like(mu)
            mu[:, :T_mu] = hyper.mu
            mu_var[:, :T_mu] = hyper.mu_var
            hyper = hyper._replace(mu=mu, mu_var=mu_var)
        tols = (self.merge_tol, self.steady_state_tol)
        L, _ = _e_step(data, self.post_, hyper, self.component_batch_size, tols, keep_covariances=False)
        inv = np.empty_like(order)
        inv[order] = np.arange(order.size)
        return L[inv]

    def _log_weighted(self, sequences):
        return self._loglik(sequences) + np.log(self.weights_)

    def score_samples(self, sequences) -> np.ndarray:
        """Per-sequence lower bound on log p(v^n) (standardised units): logsumexp_k (L_nk + log weights_k).

        Args:
            sequences: list of (n_timesteps_i, obs_dim) arrays or an (n_sequences, n_timesteps, obs_dim) array.

        Returns:
            (n_sequences,) bounds in nats.
        """
        return logsumexp(self._log_weighted(sequences), axis=1)

    def score(self, sequences) -> float:
        """Mean of :meth:`score_samples`."""
        return float(np.mean(self.score_samples(sequences)))

    def predict_proba(self, sequences) -> np.ndarray:
        """Posterior template probabilities, (n_sequences, n_templates_)."""
        lw = self._log_weighted(sequences)
        return np.exp(lw - logsumexp(lw, axis=1, keepdims=True))

    def predict(self, sequences) -> np.ndarray:
        """Most probable template of each sequence, (n_sequences,) ints in 0..n_templates_-1."""
        return np.argmax(self._log_weighted(sequences), axis=1)

    def fit_predict(self, sequences) -> np.ndarray:
        """Fit, then :meth:`predict` the same sequences (equal to ``fit(X).predict(X)`` by construction)."""
        return self.fit(sequences).predict(sequences)

    # -- generation ----------------------------------------------------------------------------------------------

    def _noise_covariances(self, k):
        """Diagonal noise variances from the modes of the Gamma posteriors (docs/math.md §10), mean if shape <= 1."""

        def var(a, b):
            return np.where(a > 1.0, b / np.maximum(a - 1.0, 1e-300), b / a)

        p = self.post_
        return var(p.a_H[k], p.b_H[k]), var(p.a_V[k], p.b_V[k]), var(p.a_1[k], p.b_1[k])

    def generative_parameters(self, component):
        """The generative LGSSM of one template as the paper samples from it (docs/math.md §10), in standardised units.

        Returns:
            dict with ``A`` (H, H), ``B`` (V, H), ``mu`` (T_mu, H) (mu_t, zero rows where mu_mode="zero"),
            ``m1`` (H,) the initial-state mean, the diagonal variances ``var_1`` (H,), ``var_H`` (H,), ``var_V``
            (V,) (modes of their Gamma posteriors), and ``scale`` (V,), ``mean`` (V,): a standardised observation
            v maps to recorded units as ``v * scale + mean``.

        Raises:
            ValueError: on a bad component.
        """
        self._check_fitted()
        if isinstance(component, bool) or not isinstance(component, numbers.Integral) or \
                not 0 <= component < self.n_templates_:
            raise ValueError(f"component must be an int in [0, {self.n_templates_ - 1}], got {component!r}")
        k = int(component)
        var_H, var_V, var_1 = self._noise_covariances(k)
        return {"A": self.post_.A[k], "B": self.post_.B[k], "mu": self.hyper_.mu[k], "m1": self.post_.m1[k],
                "var_1": np.broadcast_to(var_1, self.post_.m1[k].shape).copy(),
                "var_H": np.broadcast_to(var_H, self.post_.m1[k].shape).copy(),
                "var_V": np.broadcast_to(var_V, self.mean_.shape).copy(), "scale": self.scale_, "mean": self.mean_}

    def sample(self, n_samples=1, component=None, n_timesteps=None, random_state=None, noise=True,
               observation_noise=None):
        """Generate trajectories from the templates (docs/math.md §10), in the original units.

        Args:
            n_samples: number of trajectories.
            component: template index in 0..n_templates_-1, or None to draw templates by ``weights_``.
            n_timesteps: length; None uses each template's ``n_timesteps_``. Beyond the training length mu_t = 0
                (with a warning).
            random_state: None, int or Generator for the draws.
            noise: False gives the noise-free mean trajectory (h_1 = mean, no hidden nor observation noise).
            observation_noise: with ``noise``, whether to add the observation noise eta^v too; None follows
                ``noise`` (the paper's generation). False draws the movement itself, B h_t with h_1 and eta^h
                sampled, without the part of the data the model explains as measurement noise: what a robot
                should be commanded to execute.

        Returns:
            (X (n_samples, n_timesteps, obs_dim), y (n_samples,) template indices).

        Raises:
            ValueError: on a bad component, size or length (or lengths that differ between drawn templates when
                ``n_timesteps`` is None).
        """
        self._check_fitted()
        n_samples = _as_int("n_samples", n_samples, 1)
        check_sample_request(n_samples, 1, self.mean_.size)
        rng = np.random.default_rng(random_state)
        add_observation_noise = bool(noise) if observation_noise is None else bool(noise) and bool(observation_noise)
        if component is None:
            y = rng.choice(self.n_templates_, size=n_samples, p=self.weights_)
        else:
            if (
                isinstance(component, bool)
                or not isinstance(component, numbers.Integral)
                or not (0 <= component < self.n_templates_)
            ):
                raise ValueError(f"component must be an int in [0, {self.n_templates_ - 1}], got {component!r}")
            y = np.full(n_samples, int(component))
        if n_timesteps is None:
            lengths = self.n_timesteps_[y]
            if np.any(lengths != lengths[0]):
                raise ValueError("the drawn templates have different training lengths: pass n_timesteps")
            T = int(lengths[0])
        else:
            T = _as_int("n_timesteps", n_timesteps, 1)
        check_sample_request(n_samples, T, self.mean_.size)
        T_mu = self.hyper_.mu.shape[1]
        if T > T_mu:
            warnings.warn(
                f"n_timesteps={T} exceeds the training length {T_mu}: mu_t = 0 beyond it", UserWarning, stacklevel=2
            )
        H = self.post_.m1.shape[1]
        V = self.mean_.size
        X = np.empty((n_samples, T, V))
        for i, k in enumerate(y):
            var_H, var_V, var_1 = self._noise_covariances(k)
            A, B, mu = self.post_.A[k], self.post_.B[k], self.hyper_.mu[k]
            h = self.post_.m1[k].copy()
            if noise:
                h = h + np.sqrt(var_1) * rng.standard_normal(H)
            for t in range(T):
                if t > 0:
                    h = A @ h + (mu[t] if t < T_mu else 0.0)
                    if noise:
                        h = h + np.sqrt(var_H) * rng.standard_normal(H)
                v = B @ h
                if add_observation_noise:
                    v = v + np.sqrt(var_V) * rng.standard_normal(V)
                X[i, t] = v
        return X * self.scale_ + self.mean_, y

    # -- persistence ---------------------------------------------------------------------------------------------

    def save(self, path):
        """Write the fitted model to ``path`` (npz + JSON metadata; see :mod:`balero.learn.persistence`)."""
        from balero.learn.persistence import save_mixture

        save_mixture(self, path)

    @classmethod
    def load(cls, path) -> "BayesianLGSSMMixture":
        """Read a model written by :meth:`save`; refuses corrupt, truncated or wrong-version files."""
        from balero.learn.persistence import load_mixture

        return load_mixture(cls, path)
