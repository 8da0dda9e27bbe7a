"""Recognising a movement while it unfolds: the filter of docs/math.md §4 one frame at a time (docs/math.md §17).

Notation (docs/math.md): ``K`` components, ``H`` hidden, ``V`` observed dimensions; ``t`` frames seen so far;
``D`` candidate durations of a phase-indexed model, ``M`` its phase frames. A component is one fitted LGSSM of
the mixture; a template is what the library offers (one component, or a group of them through the model's
``template_of_``); the posterior over templates sums that of their components.

The batch evidence of a prefix of ``t`` frames, ``BayesianLGSSMMixture._loglik``, is the information-form filter
of docs/math.md §4 (c) run over those ``t`` steps, the last one without the correction S_A. Every covariance of
that filter is data-independent, so :func:`filter_bank` computes them once (up to the Riccati steady state,
docs/math.md §9.4); one new frame then costs four (K, H, H) @ (K, H) products (:func:`time_step`), and the
evidence of the prefix *as if it ended here* comes from the same step with the end-of-sequence covariance.

Phase-indexed templates (docs/math.md §15) do not know the phase of a prefix: for every candidate duration T_d
of a grid the prefix covers the first J_d phase steps, each filtered as it becomes available
(:func:`phase_step`), and the evidence is marginalised over T_d under the duration law (docs/math.md §17.2).

Everything here is a pure function of (bank, state, frame) returning a new state NamedTuple, so a Drake system can
keep the state in its context (:mod:`balero.sim.recognizer_system`); :class:`TemplateRecognizer` is the
user-facing object (``model.recognizer()``).
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np
from scipy import stats

from balero.learn import engine, parameters
from balero.learn.smoother import LOG_2PI, _converged, _spd_inverse_logdet

DEFAULT_N_DURATIONS = 48  # candidate durations of a phase-indexed recogniser (docs/math.md §17.2)
DURATION_TAIL = 5e-4  # the grid spans the predictive quantiles DURATION_TAIL .. 1 - DURATION_TAIL,
DURATION_SPAN = 2.5  # but at most this factor below the shortest and above the longest nominal duration


def logsumexp(a, axis=None, keepdims=False):
    """log sum exp along ``axis`` (-inf rows give -inf); scipy's, without its per-call overhead (a stream calls
    it every frame)."""
    a = np.asarray(a, dtype=float)
    top = np.max(a, axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - top), axis=axis, keepdims=True)) + top
    return out if keepdims else (np.squeeze(out, axis=axis) if axis is not None else out.reshape(()))


class FilterBank(NamedTuple):
    """The data-independent part of the streaming filter of K components (docs/math.md §17.1).

    Covariances are stored for steps ``0..n_stored-1``; from ``t_steady`` on (the Riccati steady state, detected as
    in :func:`balero.learn.smoother.shared_covariances`) every step uses the values at ``t_steady``: index them with
    :meth:`idx`.

    Attributes:
        A: (K, H, H) transition means.
        BR: (K, H, V) B' R, the gain of an observation on the information vector.
        R: (K, V) observation-noise precisions.
        m1: (K, H) initial-state means.
        mu: (K, T_mu, H) hidden-noise means (``mu[:, 0]`` unused); zero beyond T_mu.
        P_inv: (n_stored, K, H, H) predictive precisions P_{t|t-1}^-1.
        F_mid: (n_stored, K, H, H) filtered covariance of a sequence that goes on after t (with S_A).
        F_end: (n_stored, K, H, H) filtered covariance of a sequence that ends at t (without S_A).
        c_mid: (n_stored, K) data-independent log Z increment of a continuing step.
        c_end: (n_stored, K) that of a sequence's last step.
        offsets: (d1, dA, dB), each (K,): L = log Z + d1 + (t-1) dA + t dB (docs/math.md §4).
        mu_term: (K, T_mu) the q(mu) variance term of L for a sequence of t + 1 steps (0 unless mu_mode="bayes").
        t_steady: first step of the steady state (n_stored if none was reached).
    """

    A: np.ndarray
    BR: np.ndarray
    R: np.ndarray
    m1: np.ndarray
    mu: np.ndarray
    P_inv: np.ndarray
    F_mid: np.ndarray
    F_end: np.ndarray
    c_mid: np.ndarray
    c_end: np.ndarray
    offsets: tuple
    mu_term: np.ndarray
    t_steady: int

    def idx(self, t):
        """The stored step that serves step ``t`` (int or int array)."""
        return np.minimum(t, min(self.t_steady, self.P_inv.shape[0] - 1))

    def mu_at(self, t: int) -> np.ndarray:
        """(K, H) mu_t (zero beyond the training length)."""
        return self.mu[:, t] if t < self.mu.shape[1] else np.zeros_like(self.m1)

    def bound(self, log_z: np.ndarray, n_steps) -> np.ndarray:
        """L (docs/math.md §4) of sequences of ``n_steps`` steps from their log Z; broadcasts over trailing axes
        (log_z (K,) or (K, D) with n_steps () or (D,))."""
        d1, dA, dB = (x.reshape(x.shape + (1,) * (np.ndim(log_z) - 1)) for x in self.offsets)
        n = np.asarray(n_steps)
        mu_term = self.mu_term[:, np.minimum(n, self.mu_term.shape[1]) - 1]
        return log_z + d1 + (n - 1) * dA + n * dB + mu_term


def filter_bank(post, hyper, n_steps: int, steady_tol: float = 1e-13) -> FilterBank:
    """Precompute the covariances of the streaming filter for up to ``n_steps`` steps (docs/math.md §17.1).

    The recursion is the forward pass of :func:`balero.learn.smoother.shared_covariances`, step for step, so that a
    prefix's evidence equals the batch E-step's; it stops at the same steady state.

    Args:
        post: q(Theta) of the K components (``model.post_``).
        hyper: their hyperparameters (``model.hyper_``).
        n_steps: the most steps a stream will need covariances for (later steps reuse the last stored ones).
        steady_tol: the relative tolerance of the steady state (the model's ``steady_state_tol``; 0: none).
    """
    model = parameters.expected_model(post, hyper)
    K, H = model.m1.shape
    V = model.B.shape[1]
    A = np.asarray(model.A, dtype=float)
    At = np.swapaxes(A, 1, 2)
    BRB = np.swapaxes(model.B, 1, 2) @ (model.R[:, :, None] * model.B)
    M_end = BRB + model.S_B  # docs/math.md §4 (c): the information of a step, without S_A at the last one
    M_mid = M_end + model.S_A
    Q_inv = np.zeros((K, H, H))
    Q_inv[:, np.arange(H), np.arange(H)] = 1.0 / model.Q
    obs_const = -0.5 * V * LOG_2PI + 0.5 * np.sum(np.log(model.R), axis=1)
    n_steps = max(int(n_steps), 1)
    P_inv, F_mid, F_end, c_mid, c_end = [], [], [], [], []
    t_steady = n_steps
    for t in range(n_steps):
        if t == 0:
            Pi = np.zeros((K, H, H))
            Pi[:, np.arange(H), np.arange(H)] = model.P1
            logdet_P = -np.sum(np.log(model.P1), axis=1)
        else:
            P_pred = A @ F_mid[-1] @ At + Q_inv
            P_pred = 0.5 * (P_pred + np.swapaxes(P_pred, 1, 2))
            Pi, logdet_P = _spd_inverse_logdet(P_pred)
        Fm, logdet_mid = _spd_inverse_logdet(Pi + M_mid)
        Fe, logdet_end = _spd_inverse_logdet(Pi + M_end)
        P_inv.append(Pi)
        F_mid.append(Fm)
        F_end.append(Fe)
        c_mid.append(obs_const - 0.5 * (logdet_P + logdet_mid))
        c_end.append(obs_const - 0.5 * (logdet_P + logdet_end))
        if steady_tol > 0 and t >= 1 and _converged(Fm, F_mid[-2], steady_tol) and _converged(Pi, P_inv[-2], steady_tol):
            t_steady = t
            break
    mu_term = parameters.mu_variance_offsets(post, hyper)
    return FilterBank(
        A=A, BR=np.swapaxes(model.B * model.R[:, :, None], 1, 2), R=np.asarray(model.R, dtype=float),
        m1=np.asarray(model.m1, dtype=float), mu=np.asarray(model.mu, dtype=float), P_inv=np.stack(P_inv),
        F_mid=np.stack(F_mid), F_end=np.stack(F_end), c_mid=np.stack(c_mid), c_end=np.stack(c_end),
        offsets=parameters.bound_offsets(post), mu_term=mu_term, t_steady=t_steady,
    )


def _information_step(bank: FilterBank, f, ell, steps, v):
    """One filter step of docs/math.md §4 (c) for a batch of streams, each at its own step.

    Streams at the same stored step share its matrices (after the steady state, all do), so the work is one
    batched product per distinct step, without gathering matrices.

    Args:
        bank: the filter bank.
        f: (K, n, H) filtered means after the previous step (ignored where ``steps == 0``).
        ell: (K, n) log Z of the continuing steps so far.
        steps: (n,) int, the step each stream takes now.
        v: (n, V) the standardised observation of each stream.

    Returns:
        (f (K, n, H) the continuing filtered means, ell (K, n) with this step added as a continuing one,
        log_z_end (K, n) log Z had the sequence ended at this step).
    """
    K, n, H = f.shape
    T_mu = bank.mu.shape[1]
    # docs/math.md §4 (c): p_t = A f_{t-1} + mu_t (p_0 = m1)
    p = np.matmul(bank.A[:, None], f[..., None])[..., 0]  # (K, n, H)
    later = (steps > 0) & (steps < T_mu)
    if np.any(later):
        p[:, later] += bank.mu[:, steps[later]]
    first = steps == 0
    if np.any(first):
        p[:, first] = bank.m1[:, None]
    bv = v @ np.swapaxes(bank.BR, 1, 2)  # (K, n, H): B'R v_t
    common = -0.5 * bank.R @ (v * v).T  # (K, n): -1/2 v'Rv
    f_mid = np.empty_like(p)
    ell_new = np.empty_like(ell)
    log_z_end = np.empty_like(ell)
    i = bank.idx(steps)
    for s in np.unique(i):
        cols = np.nonzero(i == s)[0] if n > 1 else slice(None)
        pc = p[:, cols]
        Pp = np.matmul(pc, bank.P_inv[s])  # P^-1 symmetric: rows p' P^-1
        eta = Pp + bv[:, cols]  # eta_t = P^-1 p_t + B'R v_t
        fm = np.matmul(eta, bank.F_mid[s])
        fe = np.matmul(eta, bank.F_end[s])
        base = ell[:, cols] + common[:, cols] - 0.5 * np.sum(pc * Pp, axis=-1)
        f_mid[:, cols] = fm
        ell_new[:, cols] = base + bank.c_mid[s][:, None] + 0.5 * np.sum(eta * fm, axis=-1)
        log_z_end[:, cols] = base + bank.c_end[s][:, None] + 0.5 * np.sum(eta * fe, axis=-1)
    return f_mid, ell_new, log_z_end


# -- time-indexed components ---------------------------------------------------------------------------------------


class TimeState(NamedTuple):
    """Where the stream of a time-indexed model stands after ``t`` frames.

    Attributes:
        t: frames seen.
        f: (K, H) filtered means E[h_{t-1} | v_{0..t-1}] of a movement that goes on (with S_A).
        ell: (K,) log Z of the first t - 1 steps as continuing steps.
        log_z: (K,) log Z of the t frames as a whole sequence (the batch evidence's log Z); 0 before any frame.
    """

    t: int
    f: np.ndarray
    ell: np.ndarray
    log_z: np.ndarray


def time_initial_state(bank: FilterBank) -> TimeState:
    K, H = bank.m1.shape
    return TimeState(t=0, f=np.zeros((K, H)), ell=np.zeros(K), log_z=np.zeros(K))


def time_step(bank: FilterBank, state: TimeState, v: np.ndarray) -> TimeState:
    """The state after one more standardised frame ``v`` (V,) (docs/math.md §17.1): O(K H^2)."""
    steps = np.array([state.t])
    f, ell_new, log_z = _information_step(bank, state.f[:, None], state.ell[:, None], steps, v[None])
    return TimeState(t=state.t + 1, f=f[:, 0], ell=ell_new[:, 0], log_z=log_z[:, 0])


def time_loglik(bank: FilterBank, state: TimeState) -> np.ndarray:
    """(K,) L of the frames seen as one sequence (before tempering): ``BayesianLGSSMMixture._loglik``'s row."""
    if state.t == 0:
        return np.zeros_like(state.ell)
    return bank.bound(state.log_z, state.t)


def time_rest(bank: FilterBank, state: TimeState, B: np.ndarray, n_frames: int) -> np.ndarray:
    """(K, n_frames, V) E[v_s | frames seen] for the next ``n_frames`` frames (standardised): the filtered mean
    rolled forward through h_s = A h_{s-1} + mu_s, v_s = B h_s (docs/math.md §17.3)."""
    K, H = bank.m1.shape
    out = np.zeros((K, n_frames, B.shape[1]))
    h = state.f
    for i in range(n_frames):
        s = state.t + i
        h = bank.m1.copy() if s == 0 else np.einsum("kij,kj->ki", bank.A, h) + bank.mu_at(s)
        out[:, i] = np.einsum("kvh,kh->kv", B, h)
    return out


# -- phase-indexed components ----------------------------------------------------------------------------------------


class DurationGrid(NamedTuple):
    """Candidate durations of a phase-indexed recogniser and what each implies (docs/math.md §17.2).

    Attributes:
        T: (D,) candidate durations in frames, ascending.
        log_prior: (K, D) log p(T_d | k): the duration law's predictive on log T, on the grid, normalised.
        lo: (D, M) the recorded frame below each phase step u_j = j (T_d - 1) / (M - 1) (as
            :func:`balero.learn.phase.resampling_matrix`).
        frac: (D, M) the interpolation weight of the frame above.
        need: (D, M) the last recorded frame each phase step needs (``lo``, or ``lo + 1`` when ``frac > 0``).
        velocity_factor: (D,) T_d - 1, the per-movement velocity scale (docs/math.md §15.4), or ones.
    """

    T: np.ndarray
    log_prior: np.ndarray
    lo: np.ndarray
    frac: np.ndarray
    need: np.ndarray
    velocity_factor: np.ndarray


def duration_grid(law, phase_frames: int, n_durations: int = DEFAULT_N_DURATIONS,
                  per_movement_velocities: bool = False, durations=None) -> DurationGrid:
    """The grid of candidate durations (log-spaced over every template's predictive) and its interpolation.

    Args:
        law: the model's :class:`~balero.learn.phase.DurationLaw` (K components).
        phase_frames: M.
        n_durations: D, the number of candidates (when ``durations`` is None). Default 48.
        per_movement_velocities: whether the model has ``velocity_columns`` (velocities times T - 1).
        durations: optional explicit (D,) candidate durations in frames (>= 2).
    """
    nu = 2.0 * law.a
    scale = np.sqrt(law._predictive_scale2())
    if durations is None:
        # every template's central predictive interval, but no wider than a factor DURATION_SPAN either side of the
        # nominal durations: a template of few members has a heavy-tailed predictive
        lo_q = max(np.min(law.m + scale * stats.t.ppf(DURATION_TAIL, nu)), np.min(law.m) - np.log(DURATION_SPAN))
        hi_q = min(np.max(law.m + scale * stats.t.ppf(1.0 - DURATION_TAIL, nu)), np.max(law.m) + np.log(DURATION_SPAN))
        T = np.unique(np.maximum(2, np.rint(np.exp(np.linspace(lo_q, hi_q, int(n_durations))))).astype(np.int64))
    else:
        T = np.unique(np.asarray(durations, dtype=np.int64))
        if T.size == 0 or T[0] < 2:
            raise ValueError(f"durations must be frame counts >= 2, got {durations!r}")
    x = np.log(T.astype(float))
    # midpoint-rule cell widths on log T, so the grid's masses follow the density whatever the spacing
    edges = np.concatenate([[x[0] - 0.5 * (x[1] - x[0]) if x.size > 1 else x[0] - 0.5],
                            0.5 * (x[1:] + x[:-1]),
                            [x[-1] + 0.5 * (x[-1] - x[-2]) if x.size > 1 else x[0] + 0.5]])
    log_prior = law.log_predictive(x).T + np.log(np.diff(edges))[None]
    log_prior = log_prior - logsumexp(log_prior, axis=1, keepdims=True)
    M = int(phase_frames)
    lo = np.empty((T.size, M), dtype=np.int64)
    frac = np.empty((T.size, M))
    for d, Td in enumerate(T):  # as balero.learn.phase.resampling_matrix(Td, M), row by row
        u = np.linspace(0.0, Td - 1.0, M)
        lo[d] = np.minimum(np.floor(u).astype(int), Td - 2)
        frac[d] = u - lo[d]
    need = np.where(frac > 0, lo + 1, lo)
    factor = (T - 1).astype(float) if per_movement_velocities else np.ones(T.size)
    return DurationGrid(T=T, log_prior=log_prior, lo=lo, frac=frac,
                        need=need, velocity_factor=factor)


class PhaseState(NamedTuple):
    """Where the stream of a phase-indexed model stands after ``t`` frames.

    Attributes:
        t: frames seen.
        J: (D,) phase steps filtered so far under each candidate duration.
        f: (K, D, H) filtered means at step J_d - 1 (continuing).
        ell: (K, D) log Z of the first J_d - 1 steps as continuing steps.
        log_z: (K, D) log Z of the J_d steps as a whole sequence (0 where J_d = 0).
        last: (2, V) the last two recorded frames (recorded units): the interpolation needs no older one.
    """

    t: int
    J: np.ndarray
    f: np.ndarray
    ell: np.ndarray
    log_z: np.ndarray
    last: np.ndarray


def phase_initial_state(bank: FilterBank, grid: DurationGrid) -> PhaseState:
    K, H = bank.m1.shape
    D = grid.T.size
    return PhaseState(t=0, J=np.zeros(D, dtype=np.int64), f=np.zeros((K, D, H)), ell=np.zeros((K, D)),
                      log_z=np.zeros((K, D)), last=np.zeros((2, bank.R.shape[1])))


def phase_step(bank: FilterBank, grid: DurationGrid, state: PhaseState, y: np.ndarray, velocity_index,
               mean: np.ndarray, scale: np.ndarray) -> PhaseState:
    """The state after one more recorded frame ``y`` (V,), in recorded units (docs/math.md §17.2).

    Every candidate duration whose next phase step needs no later frame takes it now (at most a few per frame):
    the step's value is interpolated between the last two frames, its velocities scaled by T_d - 1 and
    standardised as the batch E-step does, then filtered.
    """
    s = state.t  # index of the new frame
    last = np.stack([state.last[1], y])
    J, f, ell, log_z = state.J.copy(), state.f.copy(), state.ell.copy(), state.log_z.copy()
    M = grid.lo.shape[1]
    while True:
        todo = np.nonzero((J < M) & (grid.need[np.arange(J.size), np.minimum(J, M - 1)] <= s))[0]
        if todo.size == 0:
            break
        j = J[todo]
        lo, frac = grid.lo[todo, j], grid.frac[todo, j]
        # the frames a step reads are s - 1 and s only (steps are taken as soon as their frames exist)
        below = last[np.clip(lo - (s - 1), 0, 1)]  # frame lo
        above = last[np.clip(lo + 1 - (s - 1), 0, 1)]  # frame lo + 1, read only where frac > 0
        # velocities per movement, then standardised frame by frame, then interpolated (the batch order)
        fac = np.ones((todo.size, y.size))
        fac[:, velocity_index] = grid.velocity_factor[todo, None]
        v = (1.0 - frac)[:, None] * ((below * fac - mean) / scale) + frac[:, None] * ((above * fac - mean) / scale)
        f_new, ell_new, log_z_new = _information_step(bank, f[:, todo], ell[:, todo], j, v)
        f[:, todo], ell[:, todo], log_z[:, todo] = f_new, ell_new, log_z_new
        J[todo] = j + 1
    return PhaseState(t=s + 1, J=J, f=f, ell=ell, log_z=log_z, last=last)


def phase_candidate_loglik(bank: FilterBank, grid: DurationGrid, state: PhaseState, beta,
                           log_weights: np.ndarray) -> np.ndarray:
    """(K, D) log p(T_d | k) + log q(k | x_d) - log w_k: each candidate duration's share of the prefix's evidence
    (docs/math.md §17.2), with x_d the prefix resampled as a movement of T_d frames and q(k | x_d) the posterior
    over components given it (weights w, tempered by ``beta`` (D,)). -inf for durations shorter than the frames
    seen; if all are, the longest stays live."""
    J = np.maximum(state.J, 1)
    L = bank.bound(state.log_z, J) * np.where(state.J > 0, 1.0, 0.0) * np.asarray(beta)  # (K, D) beta_d L_kd
    # the evidence at each candidate against the mixture's at that same candidate: a Bayes factor, comparable
    # across candidates that resample the prefix differently
    marginal = logsumexp(L + log_weights[:, None], axis=0)  # (D,)
    out = grid.log_prior + L - marginal
    alive = grid.T >= state.t
    if not np.any(alive):
        alive = grid.T == grid.T[-1]
    return np.where(alive[None], out, -np.inf)


def _take(tup, idx):
    """The components ``idx`` of a :class:`FilterBank`, :class:`TimeState` or :class:`PhaseState`."""
    if isinstance(tup, FilterBank):
        return tup._replace(
            A=tup.A[idx], BR=tup.BR[idx], R=tup.R[idx], m1=tup.m1[idx], mu=tup.mu[idx], P_inv=tup.P_inv[:, idx],
            F_mid=tup.F_mid[:, idx], F_end=tup.F_end[:, idx], c_mid=tup.c_mid[:, idx], c_end=tup.c_end[:, idx],
            offsets=tuple(x[idx] for x in tup.offsets), mu_term=tup.mu_term[idx])
    return tup._replace(f=tup.f[idx], ell=tup.ell[idx], log_z=tup.log_z[idx])


class TemplateRecognizer:
    """Recognise a movement while it unfolds: the posterior over a fitted model's templates after every frame.

    Built by :meth:`BayesianLGSSMMixture.recognizer`. Each :meth:`update` takes one recorded frame (the units the
    model was fitted in) and costs one filter step per component (docs/math.md §17), not a re-run of the prefix.
    After ``t`` frames of a time-indexed model the posterior over components equals ``model.predict_proba`` of
    those ``t`` frames; a phase-indexed model marginalises the unknown duration (docs/math.md §17.2), and
    :meth:`finish` gives ``predict_proba`` of the whole recording once it is known to have ended.

    The pure methods (:meth:`initial_state`, :meth:`advance`, :meth:`component_posterior_of`,
    :meth:`predict_rest_of`) take and return an explicit state, for a Drake system that keeps it in its context;
    the others act on the object's own stream.

    Args:
        model: a fitted :class:`~balero.learn.BayesianLGSSMMixture`.
        n_durations: candidate durations of a phase-indexed model (log-spaced over every template's duration
            predictive). Default 48. Ignored for time-indexed models.
        durations: optional explicit candidate durations (frames, >= 2) instead of that grid.
        max_frames: frames for which the filter's covariances are precomputed before the Riccati steady state
            (later frames reuse the last ones). Default: twice the training length.

    Raises:
        sklearn.exceptions.NotFittedError: before ``model.fit``.
        ValueError: on a bad ``n_durations``, ``durations`` or ``max_frames``.
    """

    def __init__(self, model, n_durations: int = DEFAULT_N_DURATIONS, durations=None, max_frames=None):
        from balero.learn.settings import as_int, phase_grid

        model._check_fitted()
        self.model = model
        self.n_components = len(model.weights_)
        self.template_of = np.asarray(getattr(model, "template_of_", np.arange(self.n_components)), dtype=np.int64)
        self.n_templates = int(self.template_of.max()) + 1
        self.obs_dim = int(model.mean_.size)
        self._log_weights = np.log(model.weights_)
        self._phase_frames = phase_grid(model)
        T_mu = model.hyper_.mu.shape[1]
        if self._phase_frames is None:
            n_steps = 2 * T_mu if max_frames is None else as_int("max_frames", max_frames, 1)
            self._grid = None
            self._velocity_index = np.zeros(0, dtype=np.int64)
        else:
            n_steps = self._phase_frames
            self._grid = duration_grid(model.duration_law_, self._phase_frames,
                                       as_int("n_durations", n_durations, 2), model._velocity_index(self.obs_dim).size > 0,
                                       durations)
            self._velocity_index = model._velocity_index(self.obs_dim)
        self._bank = filter_bank(model.predictive_posterior(), model.hyper_, n_steps, model.steady_state_tol)
        # frames after which mu_t = 0 (a time-indexed model warns once past it; a phase model never runs out)
        self._training_length = T_mu if self._phase_frames is None else np.inf
        self.reset()

    # -- the pure interface --------------------------------------------------------------------------------------

    @property
    def is_phase(self) -> bool:
        """Whether the model's templates are phase-indexed (the duration is marginalised)."""
        return self._phase_frames is not None

    @property
    def durations(self) -> np.ndarray | None:
        """(D,) the candidate durations (frames) of a phase-indexed model, None for a time-indexed one."""
        return None if self._grid is None else self._grid.T.copy()

    def initial_state(self):
        """The state before any frame (a :class:`TimeState` or a :class:`PhaseState`)."""
        if self._grid is None:
            return time_initial_state(self._bank)
        return phase_initial_state(self._bank, self._grid)

    def check_frame(self, frame) -> np.ndarray:
        """The frame as a float (V,) array; ValueError naming the problem for a wrong size or a non-finite value."""
        y = np.asarray(frame, dtype=float)
        if y.shape != (self.obs_dim,):
            raise ValueError(f"frame has shape {y.shape}, expected ({self.obs_dim},): one recorded frame of the "
                             f"model's {self.obs_dim} columns")
        bad = np.nonzero(~np.isfinite(y))[0]
        if bad.size:
            raise ValueError(f"frame has a non-finite value (NaN or inf) in column {int(bad[0])}")
        return y

    def advance(self, state, frame):
        """The state after one more recorded frame (V,), in recorded units; ``state`` is not modified."""
        y = self.check_frame(frame)
        m = self.model
        if self._grid is None:
            with np.errstate(over="ignore"):
                v = (y - m.mean_) / m.scale_
            if not np.all(np.isfinite(v)):
                raise ValueError(f"frame overflows once standardised with the fitted mean and scale (column "
                                 f"{int(np.nonzero(~np.isfinite(v))[0][0])})")
            return time_step(self._bank, state, v)
        return phase_step(self._bank, self._grid, state, y, self._velocity_index, m.mean_, m.scale_)

    def component_loglik_of(self, state) -> np.ndarray:
        """(n_components,) the tempered evidence of the frames seen under each component, log weights excluded:
        ``model._loglik`` of those frames for a time-indexed model; the duration marginal for a phase one."""
        m = self.model
        if state.t == 0:
            return np.zeros(self.n_components)
        if self._grid is None:
            beta = engine.likelihood_power(np.array([state.t]), m.evidence_frames, m.likelihood_power)[0]
            return beta * time_loglik(self._bank, state)
        beta = engine.likelihood_power(np.maximum(state.J, 1), m.evidence_frames, m.likelihood_power)
        return logsumexp(phase_candidate_loglik(self._bank, self._grid, state, beta, self._log_weights), axis=1)

    def component_posterior_of(self, state) -> np.ndarray:
        """(n_components,) q(component | frames seen); the mixture weights before any frame."""
        lw = self.component_loglik_of(state) + self._log_weights
        return np.exp(lw - logsumexp(lw))

    def template_posterior_of(self, state) -> np.ndarray:
        """(n_templates,) q(template | frames seen): the sum of each template's components."""
        return np.bincount(self.template_of, weights=self.component_posterior_of(state), minlength=self.n_templates)

    def duration_posterior_of(self, state) -> np.ndarray | None:
        """(n_components, D) q(T_d | frames seen, component) of a phase-indexed model (None if time-indexed)."""
        if self._grid is None:
            return None
        m = self.model
        beta = engine.likelihood_power(np.maximum(state.J, 1), m.evidence_frames, m.likelihood_power)
        c = phase_candidate_loglik(self._bank, self._grid, state, beta, self._log_weights)
        return np.exp(c - logsumexp(c, axis=1, keepdims=True))

    def expected_duration_of(self, state) -> np.ndarray:
        """(n_components,) the expected duration (frames) of the movement under each component: the posterior
        mean over the candidate durations (phase), or the component's ``n_timesteps_`` (time)."""
        if self._grid is None:
            return np.maximum(np.asarray(self.model.n_timesteps_, dtype=float), state.t)
        return self.duration_posterior_of(state) @ self._grid.T.astype(float)

    def predict_rest_of(self, state, n_frames: int, components=None) -> np.ndarray:
        """(n_components, n_frames, V) E[frames t .. t + n_frames - 1 | frames seen] under each component, in
        recorded units (docs/math.md §17.3). A phase-indexed component mixes its candidate durations by their
        posterior and holds the last posture once a candidate's movement has ended.

        Args:
            state: the stream's state.
            n_frames: frames ahead (>= 0).
            components: optional indices of the components to predict under (default all); the rows follow them.
        """
        from balero.learn.settings import as_int

        n_frames = as_int("n_frames", n_frames, 0)
        m = self.model
        idx = np.arange(self.n_components) if components is None else np.asarray(components, dtype=np.int64)
        w = None if self._grid is None else self.duration_posterior_of(state)[idx]  # (k, D), against all components
        bank, state = _take(self._bank, idx), _take(state, idx)
        B = m.post_.B[idx]
        if self._grid is None:
            return time_rest(bank, state, B, n_frames) * m.scale_ + m.mean_
        return self._phase_rest(bank, self._grid, state, B, n_frames, w)

    def _phase_rest(self, bank, grid, state, B, n_frames, w):
        m = self.model
        K, H = bank.m1.shape
        V, M = self.obs_dim, self._phase_frames
        out = np.zeros((K, n_frames, V))
        if n_frames == 0:
            return out
        keep = np.nonzero(np.max(w, axis=0) > 1e-8)[0]
        J = np.maximum(state.J[keep], 1)
        if state.t == 0:
            J = np.zeros_like(J)
        # phase trajectories x_j (K, d, M, V), standardised model units, from step J_d - 1 on
        X = np.zeros((K, keep.size, M, V))
        h = np.zeros((K, keep.size, H))
        for j in range(int(J.min()) - 1 if state.t else 0, M):
            start = J - 1 == j
            go = j > J - 1
            if state.t == 0 and j == 0:
                h[:] = bank.m1[:, None]
            else:
                h = np.where(go[None, :, None], np.einsum("kij,kdj->kdi", bank.A, h) + bank.mu_at(j)[:, None], h)
                h[:, start] = state.f[:, keep[start]]
            X[:, :, j] = np.einsum("kvh,kdh->kdv", B, h)
        s = state.t + np.arange(n_frames)  # (n,) frames to predict
        Td = grid.T[keep].astype(float)
        u = np.minimum(s[None, :] * (M - 1) / (Td[:, None] - 1.0), M - 1.0)  # (d, n) in phase steps
        lower = np.clip(np.floor(u).astype(int), np.maximum(J - 1, 0)[:, None], M - 2)
        frac = np.clip(u - lower, 0.0, 1.0)
        d_idx = np.arange(keep.size)[:, None]
        Z = (1.0 - frac)[None, ..., None] * X[:, d_idx, lower] + frac[None, ..., None] * X[:, d_idx, lower + 1]
        Y = Z * m.scale_ + m.mean_  # (K, d, n, V) recorded units, velocities per movement
        Y[..., self._velocity_index] /= (Td - 1.0)[None, :, None, None]
        wk = w[:, keep] / w[:, keep].sum(axis=1, keepdims=True)
        return np.einsum("kd,kdnv->knv", wk, Y)

    def template_rest(self, component_rest: np.ndarray, component_posterior: np.ndarray) -> np.ndarray:
        """(n_templates, n, V) each template's predicted rest: its components' predictions weighted by their
        posterior within the template (the conditional mean of a mixture)."""
        out = np.zeros((self.n_templates,) + component_rest.shape[1:])
        for j in range(self.n_templates):
            members = self.template_of == j
            w = component_posterior[members]
            w = w / w.sum() if w.sum() > 0 else np.full(w.size, 1.0 / w.size)
            out[j] = np.einsum("k,knv->nv", w, component_rest[members])
        return out

    # -- the stream of this object -------------------------------------------------------------------------------

    def reset(self) -> "TemplateRecognizer":
        """Forget the frames seen (start a new movement)."""
        self._state = self.initial_state()
        self._frames: list[np.ndarray] = []
        self._warned = False
        return self

    @property
    def state(self):
        """The current stream's state (see :meth:`advance`)."""
        return self._state

    @property
    def n_frames_seen(self) -> int:
        return int(self._state.t)

    def update(self, frame, posterior: bool = True):
        """Take one recorded frame (V,) (the model's units) and return the posterior over templates after it (None
        with ``posterior=False``, for a caller that reads it less often than it streams frames).

        Raises:
            ValueError: on a frame of the wrong size or with a NaN or infinite value (the stream is unchanged).
        """
        y = self.check_frame(frame)
        if self._state.t >= self._training_length and not self._warned:
            warnings.warn(f"the movement is longer than the training length ({self._training_length} frames): "
                          "mu_t = 0 beyond it", UserWarning, stacklevel=2)
            self._warned = True
        self._state = self.advance(self._state, y)
        self._frames.append(y)
        return self.template_posterior() if posterior else None

    def component_posterior(self) -> np.ndarray:
        """(n_components,) q(component | frames seen)."""
        return self.component_posterior_of(self._state)

    def template_posterior(self) -> np.ndarray:
        """(n_templates,) q(template | frames seen)."""
        return self.template_posterior_of(self._state)

    def most_likely_template(self) -> int:
        """The template of highest posterior after the frames seen."""
        return int(np.argmax(self.template_posterior()))

    def expected_remaining_frames(self) -> np.ndarray:
        """(n_templates,) the frames each template expects the movement still to take (>= 0)."""
        comp = np.maximum(self.expected_duration_of(self._state) - self._state.t, 0.0)
        p = self.component_posterior()
        return self.template_rest(comp[:, None, None], p)[:, 0, 0]

    def predict_rest(self, n_frames=None) -> np.ndarray:
        """(n_templates, n_frames, V) the conditional mean of the next ``n_frames`` frames given the frames seen,
        under each template, in recorded units (docs/math.md §17.3).

        Args:
            n_frames: how many frames ahead; None: the most likely template's expected remaining frames.
        """
        if n_frames is None:
            n_frames = int(np.rint(self.expected_remaining_frames()[self.most_likely_template()]))
        rest = self.predict_rest_of(self._state, n_frames)
        return self.template_rest(rest, self.component_posterior())

    def frames(self) -> np.ndarray:
        """(t, V) the frames seen, in recorded units."""
        return np.array(self._frames).reshape(len(self._frames), self.obs_dim)

    def finish(self) -> np.ndarray:
        """(n_templates,) the posterior over templates once the movement is known to have ended after the frames
        seen: ``model.predict_proba`` of them (over components), summed over each template's components. For a time-indexed model
        it equals :meth:`template_posterior`; a phase-indexed one then knows the duration."""
        if self._state.t < 2:
            raise ValueError(f"finish needs at least 2 frames, got {self._state.t}")
        # the model's own per-component terms, as predict_proba forms them, then summed over each template
        lw = self.model._loglik([self.frames()])[0] + self._log_weights
        return np.bincount(self.template_of, weights=np.exp(lw - logsumexp(lw)), minlength=self.n_templates)
