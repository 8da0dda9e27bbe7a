"""Kalman filter and RTS smoother for the augmented LGSSM of the VB learner (docs/math.md §4, §9).

Notation (docs/math.md): ``K`` components in a batch, ``N`` sequences, ``T`` time steps (sequences are padded to the
longest), ``H`` hidden dimensions, ``V`` observed dimensions. Time is 0-based in code: a sequence of length ``L``
occupies indices ``0..L-1``.

For one component the density whose normaliser and posterior these kernels compute is (docs/math.md §4)::

    p~(v, h) = N(h_0; m1, diag(P1)^-1)  prod_{t>=1} N(h_t; A h_{t-1} + mu_t, diag(Q)^-1)
               prod_t N(v_t; B h_t, diag(R)^-1)
               exp(-1/2 sum_{t<L-1} h_t' S_A h_t - 1/2 sum_{t<=L-1} h_t' S_B h_t)

The two mean-field corrections are *unnormalised* (no 2*pi terms), so ``log Z = log int p~(v, h) dh`` is the
information-form filter's log-likelihood and the VB bound ``L_nk`` is ``log Z`` plus the scalar deltas of §4.

Design (docs/math.md §9): every covariance (``P_{t|t-1}``, ``F_t``, ``J_t``, smoothed ``Sigma_t``, cross-covariances,
log-determinants, entropies) is independent of the data, so :func:`shared_covariances` computes it once per
component; :func:`smoothed_means` then runs the linear mean recursions for all sequences of all components of a
batch, one ``(K, N, .) @ (K, ., H)`` product per time step and pass. Sequences of different lengths share the forward pass; each distinct
length needs its own backward covariance pass, and these are run together as "branches" that are merged with the
longest one as soon as they agree to ``merge_tol`` (the backward recursion contracts, so they agree after a few
tens of steps); before merging every branch is exact.

:func:`kalman_smoother_reference` is the straightforward per-sequence implementation (covariance form, Joseph
update, the augmented observation written literally, docs/math.md §4 variant (a)); the tests and the benchmark compare
the batched kernels against it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

LOG_2PI = float(np.log(2.0 * np.pi))
STEADY_CHUNK = 16  # time steps per chunk of the steady-state mean pass


class AugmentedLGSSM(NamedTuple):
    """The augmented LGSSM of docs/math.md §4 for a batch of ``K`` components (see the module docstring).

    Attributes:
        A: (K, H, H) transition matrices (posterior means of A).
        B: (K, V, H) emission matrices (posterior means of B).
        Q: (K, H) hidden-noise precisions (diagonal of <Sigma_H^-1>).
        R: (K, V) observation-noise precisions (diagonal of <Sigma_V^-1>).
        P1: (K, H) initial-state precisions (diagonal of <Sigma^-1>).
        m1: (K, H) initial-state means.
        mu: (K, T, H) hidden-noise means; ``mu[:, 0]`` is unused.
        S_A: (K, H, H) PSD correction on h_0..h_{L-2} (sum_i G_i^-1).
        S_B: (K, H, H) PSD correction on h_0..h_{L-1} (V G_B^-1).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P1: np.ndarray
    m1: np.ndarray
    mu: np.ndarray
    S_A: np.ndarray
    S_B: np.ndarray


class SharedCovariances(NamedTuple):
    """Data-independent results of the filter and smoother, per component and per distinct length.

    Attributes:
        lengths: (G,) distinct sequence lengths, ascending.
        t_steady: first time index of the Riccati steady state (T if none was reached): for t >= t_steady,
            P_inv[t], F[t] and J[t] equal their values at ``t_steady``, so they are stored up to it only; index
            them with ``min(t, t_steady)``.
        P_inv: (min(T, t_steady+1), K, H, H) predictive precisions P_{t|t-1}^-1.
        F: (min(T, t_steady+1), K, H, H) filtered covariances of a sequence that continues after t (with S_A).
        F_end: (G, K, H, H) filtered covariance at the last step of a length-``lengths[g]`` sequence (no S_A);
            it is also the smoothed covariance there.
        J: (min(T-1, t_steady+1), K, H, H) RTS gains J_t = F_t A' P_{t+1|t}^-1.
        loglik_const: (G, K) data-independent part of log Z for each length.
        entropy: (G, K) entropy of q(h) for each length.
        sum_cov: (G, K, H, H) sum over t of the smoothed covariances Sigma_t.
        sum_cross: (G, K, H, H) sum over t>=1 of Cov(h_t, h_{t-1}).
        cov_first: (G, K, H, H) smoothed covariance of h_0.
        cov: (G, T, K, H, H) smoothed covariances per t (zero past the length), or None unless requested.
        cross: (G, T, K, H, H) Cov(h_t, h_{t-1}) per t (``cross[:, 0] = 0``), or None unless requested.
    """

    lengths: np.ndarray
    t_steady: int
    P_inv: np.ndarray
    F: np.ndarray
    F_end: np.ndarray
    J: np.ndarray
    loglik_const: np.ndarray
    entropy: np.ndarray
    sum_cov: np.ndarray
    sum_cross: np.ndarray
    cov_first: np.ndarray
    cov: np.ndarray | None
    cross: np.ndarray | None


class SmoothedMeans(NamedTuple):
    """Data-dependent results of the smoother.

    Attributes:
        m: (K, T, N, H) smoothed means <h_t>, time-major per component, exactly zero past each sequence's end.
        loglik: (K, N) log Z of each sequence under each component (includes ``loglik_const``).
    """

    m: np.ndarray
    loglik: np.ndarray


class ReferencePosterior(NamedTuple):
    """Per-sequence smoother output of :func:`kalman_smoother_reference`.

    Attributes:
        m: (L, H) smoothed means.
        cov: (L, H, H) smoothed covariances.
        cross: (L, H, H) Cov(h_t, h_{t-1}); ``cross[0] = 0``.
        log_z: log Z (scalar).
        entropy: entropy of q(h) (scalar).
    """

    m: np.ndarray
    cov: np.ndarray
    cross: np.ndarray
    log_z: float
    entropy: float


def _T(X: np.ndarray) -> np.ndarray:
    return np.swapaxes(X, -1, -2)


def _spd_inverse_logdet(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and log-determinant of a stack of SPD matrices through their Cholesky factors.

    Args:
        X: (..., H, H) symmetric positive definite.

    Returns:
        (X^-1 (..., H, H), log|X| (...,)).

    Raises:
        np.linalg.LinAlgError: if some matrix is not positive definite.
    """
    L = np.linalg.cholesky(X)
    L_inv = np.linalg.inv(L)  # triangular; inverting the factor keeps X^-1 = L^-T L^-1 exactly symmetric
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    return _T(L_inv) @ L_inv, logdet


def check_model(model: AugmentedLGSSM) -> tuple[int, int, int, int]:
    """Validate the shapes of a model batch.

    Returns:
        (K, T, H, V).

    Raises:
        ValueError: naming the inconsistent field.
    """
    K, H = np.shape(model.m1)
    V = np.shape(model.B)[1]
    expected = {
        "A": (K, H, H),
        "B": (K, V, H),
        "Q": (K, H),
        "R": (K, V),
        "P1": (K, H),
        "m1": (K, H),
        "S_A": (K, H, H),
        "S_B": (K, H, H),
    }
    for name, shape in expected.items():
        if np.shape(getattr(model, name)) != shape:
            raise ValueError(f"model.{name} has shape {np.shape(getattr(model, name))}, expected {shape}")
    mu_shape = np.shape(model.mu)
    if len(mu_shape) != 3 or mu_shape[0] != K or mu_shape[2] != H:
        raise ValueError(f"model.mu has shape {mu_shape}, expected ({K}, T, {H})")
    return K, mu_shape[1], H, V


def _buffer(workspace: dict | None, name: str, shape: tuple) -> np.ndarray:
    """An uninitialised array of ``shape``, reusing ``workspace[name]``'s memory when it is large enough.

    Page faults on freshly mapped memory dominated the mean pass here (a first call 4x slower than the next), so
    the estimator keeps one workspace per fit.
    """
    size = int(np.prod(shape))
    if workspace is None:
        return np.empty(shape)
    buf = workspace.get(name)
    if buf is None or buf.size < size:
        buf = workspace[name] = np.empty(size)
    return buf[:size].reshape(shape)


def _converged(new: np.ndarray, old: np.ndarray, tol: float) -> bool:
    return bool(np.max(np.abs(new - old)) <= tol * np.max(np.abs(new)))


def shared_covariances(
    model: AugmentedLGSSM,
    lengths: np.ndarray,
    *,
    merge_tol: float = 1e-13,
    steady_tol: float = 1e-13,
    return_marginals: bool = False,
) -> SharedCovariances:
    """Forward (information form) and backward (RTS) covariance recursions, once per component.

    docs/math.md §4 (c): Lambda_t = P_{t|t-1}^-1 + B'RB + S_B + [t < L-1] S_A, F_t = Lambda_t^-1,
    P_{t+1|t} = A F_t A' + Q^-1. Backward: Sigma_t = F_t - J_t A F_t + J_t Sigma_{t+1} J_t',
    Cov(h_{t+1}, h_t) = Sigma_{t+1} J_t'. Entropy via log|F_t^-1 + A'QA| = log|P_{t+1|t}| + sum log Q + log|Lambda_t|
    (matrix determinant lemma), which avoids forming F_t - J_t P J_t'.

    Riccati steady state (docs/math.md §9, optional speed-up): the forward recursion does not depend on the data and
    converges geometrically; once F_t and P_{t|t-1}^-1 change by less than ``steady_tol`` (relative max-abs) in
    one step, they are held constant, and so is the backward recursion once it has converged in that region.
    At the default 1e-13 the result equals the full recursion to rounding; 0 disables it.

    Args:
        model: the component batch (the length of ``model.mu`` must cover ``max(lengths)``).
        lengths: (N,) or (G,) sequence lengths (>= 1); duplicates are allowed.
        merge_tol: relative max-abs difference under which a shorter length's backward branch is merged with the
            longest one (0 disables merging; every branch is then run to t = 0).
        steady_tol: relative tolerance of the steady state (0 disables it).
        return_marginals: also return the per-t smoothed covariances (memory G*T*K*H*H; for tests).

    Returns:
        :class:`SharedCovariances`.

    Raises:
        ValueError: on inconsistent shapes or lengths.
    """
    K, T_mu, H, V = check_model(model)
    ulen = np.unique(np.asarray(lengths, dtype=np.int64))
    if ulen.size == 0 or ulen[0] < 1:
        raise ValueError("lengths must be a non-empty array of positive integers")
    T = int(ulen[-1])
    if T_mu < T:
        raise ValueError(f"model.mu covers {T_mu} time steps, but the longest sequence has {T}")
    G = ulen.size
    end_group = {int(L) - 1: g for g, L in enumerate(ulen)}  # end index -> group

    A, B, Q, R, P1 = (np.asarray(x, dtype=float) for x in (model.A, model.B, model.Q, model.R, model.P1))
    At = _T(A)
    BRB = _T(B) @ (R[:, :, None] * B)
    M_end = BRB + model.S_B  # (K, H, H) information gain at a sequence's last step
    M_mid = M_end + model.S_A
    Q_inv = np.zeros((K, H, H))
    Q_inv[:, np.arange(H), np.arange(H)] = 1.0 / Q
    sum_log_Q = np.sum(np.log(Q), axis=1)
    obs_const = -0.5 * V * LOG_2PI + 0.5 * np.sum(np.log(R), axis=1)  # (K,)

    P_inv = np.empty((T, K, H, H))
    F = np.empty((T, K, H, H))
    F_end = np.empty((G, K, H, H))
    J = np.empty((max(T - 1, 0), K, H, H))
    loglik_const = np.empty((G, K))
    entropy = np.empty((G, K))
    cum_loglik = np.zeros(K)  # sum_{s<=t} of the log Z terms of continuing steps
    cum_ent = np.zeros(K)  # sum_{s<t} log|F_s^-1 + A'QA|
    logdet_lam_prev = None
    t_steady = T

    def end_step(t, g, Pi, logdet_P, cum_l, cum_e):
        F_end[g], logdet_lam_end = _spd_inverse_logdet(Pi + M_end)
        loglik_const[g] = cum_l + obs_const - 0.5 * (logdet_P + logdet_lam_end)
        # docs/math.md §4: H[q(h)] = L H/2 (1 + log 2pi) + 1/2 log|Sigma_{L-1}| - 1/2 sum_{t<L-1} log|F_t^-1 + A'QA|
        entropy[g] = 0.5 * (t + 1) * H * (1.0 + LOG_2PI) - 0.5 * logdet_lam_end - 0.5 * cum_e

    for t in range(T):
        if t == 0:
            Pi = np.zeros((K, H, H))
            Pi[:, np.arange(H), np.arange(H)] = P1
            logdet_P = -np.sum(np.log(P1), axis=1)
        else:
            P_pred = A @ F[t - 1] @ At + Q_inv
            P_pred = 0.5 * (P_pred + _T(P_pred))
            Pi, logdet_P = _spd_inverse_logdet(P_pred)
            J[t - 1] = F[t - 1] @ At @ Pi
            cum_ent += logdet_P + sum_log_Q + logdet_lam_prev
        P_inv[t] = Pi
        if t in end_group:
            end_step(t, end_group[t], Pi, logdet_P, cum_loglik, cum_ent)
        if t < T - 1:
            F[t], logdet_lam = _spd_inverse_logdet(Pi + M_mid)
            cum_loglik += obs_const - 0.5 * (logdet_P + logdet_lam)
            logdet_lam_prev = logdet_lam
            if (
                steady_tol > 0
                and t >= 1
                and t < T - 2
                and _converged(F[t], F[t - 1], steady_tol)
                and _converged(Pi, P_inv[t - 1], steady_tol)
            ):
                t_steady = t
                break
        else:
            F[t] = F_end[G - 1]

    if t_steady < T:
        ts = t_steady
        J[ts] = F[ts] @ At @ P_inv[ts]
        # every later step repeats step ts: per-step loglik and entropy increments
        d_loglik = obs_const - 0.5 * (logdet_P + logdet_lam)
        d_ent = logdet_P + sum_log_Q + logdet_lam
        for g in np.nonzero(ulen - 1 > ts)[0]:
            e = int(ulen[g]) - 1
            # continuing steps ts+1 .. e-1, then the end step e; entropy terms for s = ts .. e-1
            end_step(e, int(g), P_inv[ts], logdet_P, cum_loglik + (e - ts - 1) * d_loglik, cum_ent + (e - ts) * d_ent)
        P_inv, F, J = P_inv[: ts + 1], F[: ts + 1], J[: ts + 1]

    sum_cov, sum_cross, cov_first, cov, cross = _backward_covariances(
        A, F, F_end, J, ulen, t_steady, merge_tol, steady_tol, return_marginals
    )
    return SharedCovariances(
        lengths=ulen,
        t_steady=t_steady,
        P_inv=P_inv,
        F=F,
        F_end=F_end,
        J=J,
        loglik_const=loglik_const,
        entropy=entropy,
        sum_cov=sum_cov,
        sum_cross=sum_cross,
        cov_first=cov_first,
        cov=cov,
        cross=cross,
    )


def _backward_covariances(A, F, F_end, J, ulen, t_steady, merge_tol, steady_tol, return_marginals):
    """Backward covariance passes for every distinct length (docs/math.md §9, variable lengths).

    Steady region (t >= t_steady): the recursion has constant coefficients and every length ending there starts
    from the same F_end, so each is a time shift of one sequence S_j = Sigma_{end-j} (S_0 = F_end,
    S_{j+1} = C + J S_j J'), computed once until it converges; sums over t follow from prefix sums of S.
    Transient region (t < t_steady) and lengths ending there: the passes run together as branches and merge
    with the longest one as soon as they agree to ``merge_tol``. Exact up to the two tolerances.
    """
    T = int(ulen[-1])
    K, H = F.shape[1], F.shape[2]
    G = ulen.size
    sum_cov = np.zeros((G, K, H, H))
    sum_cross = np.zeros((G, K, H, H))
    cov_first = np.zeros((G, K, H, H))
    cov = np.zeros((G, T, K, H, H)) if return_marginals else None
    cross = np.zeros((G, T, K, H, H)) if return_marginals else None
    ends = ulen - 1
    ref = G - 1  # the longest length: every other branch merges into it
    active: list[int] = []
    sig: dict[int, np.ndarray] = {}
    merges: list[tuple[int, int, int, np.ndarray, np.ndarray]] = []  # (g, into, t, into's sums at that time)
    t_top = T - 1

    if t_steady < T:
        ts = t_steady
        t_top = ts - 1
        Jss = J[ts]
        Css = F[ts] - Jss @ A @ F[ts]
        S_list, X_list = [F_end[ref]], []
        converged = False
        while len(S_list) - 1 < T - 1 - ts:
            prev = S_list[-1]
            X_list.append(prev @ _T(Jss))  # Cov(h_{t+1}, h_t) with Sigma_{t+1} = prev
            nxt = Css + Jss @ prev @ _T(Jss)
            S_list.append(0.5 * (nxt + _T(nxt)))
            if steady_tol > 0 and _converged(S_list[-1], prev, steady_tol):
                converged = True
                break
        S = np.stack(S_list)  # (nS, K, H, H); S[-1] is the fixed point if converged
        nS = S.shape[0]
        X_last = S[-1] @ _T(Jss)
        A_pre = np.concatenate([np.zeros((1, K, H, H)), np.cumsum(S, axis=0)])  # A_pre[n] = sum_{i<n} S_i
        X_all = np.stack(X_list) if X_list else np.zeros((0, K, H, H))
        X_pre = np.concatenate([np.zeros((1, K, H, H)), np.cumsum(X_all, axis=0)])

        def s_sum(n):  # sum_{i<n} S_i
            return A_pre[n] if n <= nS else A_pre[nS] + (n - nS) * S[-1]

        def x_sum(n):  # sum_{i<n} X_i
            return X_pre[n] if n <= X_all.shape[0] else X_pre[-1] + (n - X_all.shape[0]) * X_last

        rep = None  # the branch that carries every length whose S has converged by t_steady
        for g in range(G - 1, -1, -1):
            d = int(ends[g]) - ts
            if d < 0:
                break
            sum_cov[g] += s_sum(d + 1)
            sum_cross[g] += x_sum(d)
            if return_marginals:
                idx = np.minimum(ends[g] - np.arange(ts, ends[g] + 1), nS - 1)
                cov[g, ts : ends[g] + 1] = S[idx]
                for i in range(d):
                    cross[g, ends[g] - i] = X_all[i] if i < X_all.shape[0] else X_last
            if converged and d >= nS - 1:
                if rep is None:
                    rep = g
                    sig[g] = S[-1].copy()
                    active.append(g)
                else:
                    merges.append((g, rep, ts, sum_cov[rep].copy(), sum_cross[rep].copy()))
            else:
                sig[g] = S[min(d, nS - 1)].copy()
                active.append(g)
        if ts == 0:  # cannot happen (t_steady >= 1), kept for safety
            for g in active:
                cov_first[g] = sig[g]

    for t in range(t_top, -1, -1):
        if active:
            Jt = J[t]
            C = F[t] - Jt @ A @ F[t]  # shared part F_t - J_t P_{t+1|t} J_t'
            stack = np.stack([sig[g] for g in active])  # (n_active, K, H, H)
            xc = stack @ _T(Jt)  # Cov(h_{t+1}, h_t)
            new = C + Jt @ stack @ _T(Jt)
            new = 0.5 * (new + _T(new))
            for i, g in enumerate(active):
                sig[g] = new[i]
                sum_cov[g] += new[i]
                sum_cross[g] += xc[i]
                if return_marginals:
                    cov[g, t] = new[i]
                    cross[g, t + 1] = xc[i]
        for g in np.nonzero(ends == t)[0]:
            g = int(g)
            sig[g] = F_end[g].copy()
            sum_cov[g] += F_end[g]
            active.append(g)
            if return_marginals:
                cov[g, t] = F_end[g]
        if t == 0:
            for g in active:
                cov_first[g] = sig[g]
            break
        if merge_tol > 0 and len(active) > 1 and ref in sig:
            scale = np.max(np.abs(sig[ref]))
            keep = []
            for g in active:
                if g != ref and np.max(np.abs(sig[g] - sig[ref])) <= merge_tol * scale:
                    merges.append((g, ref, t, sum_cov[ref].copy(), sum_cross[ref].copy()))
                    del sig[g]
                else:
                    keep.append(g)
            active = keep
    # Sigma^g_s == Sigma^into_s for s < t0 (merged at t0), so those sums are the target's; resolve the latest
    # merges (smallest t0) first, because a target may itself have merged later.
    for g, into, t0, cov_at, cross_at in sorted(merges, key=lambda item: item[2]):
        sum_cov[g] += sum_cov[into] - cov_at
        sum_cross[g] += sum_cross[into] - cross_at
        cov_first[g] = cov_first[into]
        if return_marginals:
            cov[g, :t0] = cov[into, :t0]
            cross[g, 1 : t0 + 1] = cross[into, 1 : t0 + 1]
    return sum_cov, sum_cross, cov_first, cov, cross


def smoothed_means(
    model: AugmentedLGSSM,
    shared: SharedCovariances,
    v: np.ndarray,
    lengths: np.ndarray,
    *,
    time_major: bool = False,
    out: np.ndarray | None = None,
    workspace: dict | None = None,
) -> SmoothedMeans:
    """Filtered and smoothed means and log Z for all sequences of all components in a batch.

    Sequences are processed sorted by length, longest first, so the sequences still running at step t are a
    prefix. Both recursions run on the information vector eta_t = P_t^-1 p_t + B'R v_t (docs/math.md §4 (c)), so
    that each time step is one GEMM per component with the constant terms folded in through a column of ones
    (row-vector form, one row per sequence)::

        forward   eta_t = [1, eta_{t-1}, v_t] @ [mu_t P_t^-1; J_{t-1}; R B]        (J_{t-1}' = P_t^-1 A F_{t-1})
        backward  m_t   = [1, eta_t, m_{t+1}] @ [-mu_{t+1} J_t'; C_t'; J_t']         (C_t = F_t - J_t A F_t)

    the backward step being m_t = f_t + J_t (m_{t+1} - A f_t - mu_{t+1}) with f_t = F_t eta_t; a sequence's last
    step has m_t = f_t with ``F_end``. This does 6H^2 + 4VH flops per (t, n, k) where the filter form did
    10H^2 + 2VH, in two GEMMs per step instead of five. The GEMM operands sit in small buffers that stay in
    cache; only eta_t (for the backward pass) and m_t go to main memory.

    log Z's data term comes from the smoothed means: log p~ is -1/2 h'Lambda h + b'h - c/2 in the stacked h, so
    log Z = 1/2 b'm - c/2 + (log-determinants, ``shared.loglik_const``), with b_t = B'R v_t + g_t and g_t, c
    independent of the data. Pass sequences already sorted (as the estimator does) to avoid copies.

    Args:
        model: the component batch.
        shared: :func:`shared_covariances` of ``model`` for these lengths.
        v: (N, T, V) observations (or (T, N, V) with ``time_major=True``), padded past each length (values there
            are ignored).
        lengths: (N,) sequence lengths.
        time_major: whether ``v`` is (T, N, V).
        out: optional (K, T, N, H) buffer for the smoothed means.
        workspace: optional dict in which scratch buffers are kept between calls.

    Returns:
        :class:`SmoothedMeans`, with sequences in the order given.

    Raises:
        ValueError: on inconsistent shapes.
    """
    K, T_mu, H, V = check_model(model)
    lengths = np.asarray(lengths, dtype=np.int64)
    vt = v if time_major else np.swapaxes(v, 0, 1)
    T_pad, N, V_data = vt.shape
    if V_data != V or lengths.shape != (N,) or lengths.max() > T_pad or lengths.min() < 1:
        raise ValueError(f"v has shape {v.shape} and lengths {lengths.shape}, inconsistent with obs_dim={V}")
    order = np.argsort(-lengths, kind="stable")
    permuted = not np.array_equal(order, np.arange(N))
    if permuted:
        vt = vt[:, order]
        lengths = lengths[order]
    T = int(lengths[0])
    group = np.searchsorted(shared.lengths, lengths)
    if not np.array_equal(shared.lengths[np.minimum(group, shared.lengths.size - 1)], lengths):
        raise ValueError("shared covariances were computed for other lengths")
    n_alive = np.sum(lengths[None, :] > np.arange(T + 1)[:, None], axis=1)  # (T+1,) sequences with index t
    ts = min(shared.t_steady, T)

    if out is None or permuted:
        m = np.zeros((K, T_pad, N, H))
    else:
        m = out
        if m.shape != (K, T_pad, N, H):
            raise ValueError(f"out has shape {m.shape}, expected {(K, T_pad, N, H)}")
    m[:, T:] = 0.0

    A, Q, m1 = model.A, model.Q, model.m1
    mu = model.mu[:, :T]
    BRt = _T(np.swapaxes(model.B * model.R[:, :, None], 1, 2))  # (K, V, H): rows of v_t -> B'R v_t

    def idx(t):  # P_inv, F, J are stored up to the steady state
        return min(t, ts)

    # data-independent rows of the two GEMMs and of b_t (row form; mu[:, 0] is unused)
    muP = np.empty((K, T, H))  # mu_t P_t^-1, m1 P_0^-1 at t = 0
    muP[:, 0] = (m1[:, None, :] @ shared.P_inv[0])[:, 0]
    t_tr = min(ts, T - 1)  # transient steps 1..t_tr have their own P_t^-1
    if t_tr >= 1:
        muP[:, 1 : t_tr + 1] = np.einsum("kth,tkhj->ktj", mu[:, 1 : t_tr + 1], shared.P_inv[1 : t_tr + 1])
    if t_tr + 1 < T:
        muP[:, t_tr + 1 :] = mu[:, t_tr + 1 :] @ shared.P_inv[ts]
    muJ = np.empty((K, max(T - 1, 0), H))  # -mu_{t+1} J_t'
    if T > 1:
        j_tr = min(ts, T - 2)
        muJ[:, : j_tr + 1] = -np.einsum("kth,tkjh->ktj", mu[:, 1 : j_tr + 2], shared.J[: j_tr + 1])
        if j_tr + 1 < T - 1:
            muJ[:, j_tr + 1 :] = -(mu[:, j_tr + 2 :] @ np.ascontiguousarray(_T(shared.J[ts])))
    muQA = (mu * Q[:, None, :]) @ A  # (K, T, H): row t is (A' Q mu_t)'
    g = np.zeros((K, T, H))  # b_t - B'R v_t for a sequence that continues after t
    g[:, 0] = model.P1 * m1
    g[:, 1:] = mu[:, 1:] * Q[:, None, :]
    g[:, :-1] -= muQA[:, 1:]
    # c (without v'Rv): m1' P1 m1 + sum_{1 <= t < L} mu_t' Q mu_t, per length
    c_cum = np.einsum("kh,kh->k", m1, model.P1 * m1)[:, None] + np.concatenate(
        [np.zeros((K, 1)), np.cumsum(np.einsum("kth,kth->kt", mu[:, 1:], mu[:, 1:] * Q[:, None, :]), axis=1)], axis=1
    )  # (K, T): value for a sequence of length t + 1
    n_C = min(ts, T - 2) + 1  # C_t = F_t - J_t A F_t for t < T - 1, constant from ts on
    C_T = _T(shared.F[:n_C] - shared.J[:n_C] @ A @ shared.F[:n_C]) if T > 1 else None

    # GEMM operands live in two-slot buffers that stay in cache: X[:, s] = [1, eta_{t-1}, v_t] (forward) and
    # [1, eta_t, m_{t+1}] (backward); eta_t is kept for the backward pass in ``eta_all``, m_t goes to ``m``.
    W = 2 * H + 1
    X = _buffer(workspace, "X", (K, 2, N, 1 + H + max(H, V)))
    X[:, :, :, 0] = 1.0
    X[:, 0, :, 1 : H + 1] = 0.0  # eta_{-1}: m1 enters through mu_0 P_0^-1 = m1 P_0^-1
    eta_all = _buffer(workspace, "eta", (K, T, N, H))
    Wf = np.zeros((K, 1 + H + V, H))  # forward matrix [mu_t P_t^-1; J_{t-1}; R B]
    Wf[:, H + 1 :] = BRt
    Wb = np.empty((K, W, H))  # backward matrix [-mu_{t+1} J_t'; C_t'; J_t']
    S = np.zeros((K, N))  # sum_t b_t . m_t
    end_groups = {int(shared.lengths[i]) - 1: i for i in range(shared.lengths.size)}
    if n_alive[T - 1] < N:  # variable lengths: padding must add nothing to b'm
        vt = np.where((np.arange(T_pad)[:, None] < lengths[None, :])[:, :, None], vt, 0.0)

    # --- forward pass
    for t in range(T):
        na, ne = n_alive[t], n_alive[t + 1]  # alive at t; continuing after t: [0, ne)
        x = X[:, t % 2]
        x[:, :na, H + 1 : H + 1 + V] = vt[t, :na]
        Wf[:, 0] = muP[:, t]
        if 1 <= t <= ts + 1:
            Wf[:, 1 : H + 1] = shared.J[idx(t - 1)]
        eta = np.matmul(x[:, :na, : 1 + H + V], Wf, out=eta_all[:, t, :na])
        if ne:
            X[:, (t + 1) % 2, :ne, 1 : H + 1] = eta[:, :ne]
        if ne < na:  # sequences ending at t: m_t = f_t with the filtered covariance without S_A
            f_end = np.matmul(eta[:, ne:na], shared.F_end[end_groups[t]], out=m[:, t, ne:na])
            if t < T - 1:  # b_t of a sequence ending at t has no -A'Q mu_{t+1}
                S[:, ne:na] += np.einsum("kh,knh->kn", muQA[:, t + 1], f_end)
        m[:, t, na:] = 0.0  # sequences that have ended

    # --- backward pass, in chunks of time steps whose means then go into b'm while in cache
    G = np.empty((K, STEADY_CHUNK, H, V + 1))  # [g_t', R B'] so that m_t @ G_t . [1, v_t] = b_t . m_t
    G[:, :, :, 1:] = _T(BRt)[:, None]
    set_at = None  # idx(t) whose C_t, J_t are in Wb
    for t1 in range(T, 0, -STEADY_CHUNK):
        t0 = max(0, t1 - STEADY_CHUNK)
        for t in range(t1 - 1, t0 - 1, -1):
            x = X[:, t % 2]
            if t < T - 1:
                ne = n_alive[t + 1]
                x[:, :ne, 1 : H + 1] = eta_all[:, t, :ne]
                Wb[:, 0] = muJ[:, t]
                if idx(t) != set_at:
                    set_at = idx(t)
                    Wb[:, 1 : H + 1] = C_T[set_at]
                    Wb[:, H + 1 :] = _T(shared.J[set_at])
                # in row halves above OpenBLAS's threading threshold (M N K > 2^18): its threads cost more than
                # they gave on these shapes, and they collide with fit()'s own threads
                h = ne // 2 if ne * W * H > 2**18 else ne
                np.matmul(x[:, :h, :W], Wb, out=m[:, t, :h])
                if h < ne:
                    np.matmul(x[:, h:ne, :W], Wb, out=m[:, t, h:ne])
            if t:
                na = n_alive[t]
                X[:, (t - 1) % 2, :na, H + 1 : W] = m[:, t, :na]
        Lc = t1 - t0
        G[:, :Lc, :, 0] = g[:, t0:t1]
        Y = np.matmul(m[:, t0:t1], G[:, :Lc], out=_buffer(workspace, "Y", (K, Lc, N, V + 1)))
        S += np.einsum("ktnj,tnj->kn", Y[..., 1:], vt[t0:t1]) + np.sum(Y[..., 0], axis=1)
    # -1/2 sum_t v_t' R v_t (padding excluded)
    alive_all = (np.arange(T_pad)[:, None] < lengths[None, :])[:, :, None]
    v2 = np.sum(np.where(alive_all, vt, 0.0) ** 2, axis=0)  # (N, V)
    loglik = 0.5 * (S - c_cum[:, lengths - 1]) - 0.5 * (model.R @ v2.T) + shared.loglik_const[group].T
    if permuted:
        inv = np.empty(N, dtype=np.int64)
        inv[order] = np.arange(N)
        m = m[:, :, inv]
        loglik = loglik[:, inv]
        if out is not None:
            out[...] = m
            m = out
    return SmoothedMeans(m=m, loglik=loglik)


def kalman_smoother_reference(model: AugmentedLGSSM, v: np.ndarray, k: int = 0) -> ReferencePosterior:
    """Straightforward per-sequence smoother for one component (docs/math.md §4 variant (a)).

    Covariance-form Kalman filter on the literally augmented observation [v_t; 0_H; 0_H] with emission
    [B; U_A; U_B] (U'U = S, Cholesky) and noise blkdiag(R^-1, I, I), Joseph update, then a standard RTS smoother.
    The fictitious observations' normalisers (H/2 log 2pi each) are added back so that ``log_z`` follows this
    module's convention.

    Args:
        model: a component batch; component ``k`` is used.
        v: (L, V) one sequence.
        k: component index.

    Returns:
        :class:`ReferencePosterior`.
    """
    A, B, Q, R, P1, m1 = (np.asarray(x[k], dtype=float) for x in model[:6])
    mu, S_A, S_B = model.mu[k], model.S_A[k], model.S_B[k]
    L_len, V = v.shape
    H = A.shape[0]
    U_A = np.linalg.cholesky(S_A).T
    U_B = np.linalg.cholesky(S_B).T
    f = np.zeros((L_len, H))
    Fc = np.zeros((L_len, H, H))
    preds = np.zeros((L_len, H))
    Ppreds = np.zeros((L_len, H, H))
    log_z = 0.0
    for t in range(L_len):
        if t == 0:
            p, P = m1.copy(), np.diag(1.0 / P1)
        else:
            p = A @ f[t - 1] + mu[t]
            P = A @ Fc[t - 1] @ A.T + np.diag(1.0 / Q)
        preds[t], Ppreds[t] = p, P
        if t < L_len - 1:
            Bt = np.vstack([B, U_A, U_B])
            vt = np.concatenate([v[t], np.zeros(2 * H)])
            noise = np.diag(np.concatenate([1.0 / R, np.ones(2 * H)]))
            n_fict = 2
        else:
            Bt = np.vstack([B, U_B])
            vt = np.concatenate([v[t], np.zeros(H)])
            noise = np.diag(np.concatenate([1.0 / R, np.ones(H)]))
            n_fict = 1
        S = Bt @ P @ Bt.T + noise
        resid = vt - Bt @ p
        sign, logdet = np.linalg.slogdet(S)
        log_z += -0.5 * (len(vt) * LOG_2PI + logdet + resid @ np.linalg.solve(S, resid))
        log_z += n_fict * 0.5 * H * LOG_2PI
        Kg = P @ Bt.T @ np.linalg.inv(S)
        f[t] = p + Kg @ resid
        IK = np.eye(H) - Kg @ Bt
        Fc[t] = IK @ P @ IK.T + Kg @ noise @ Kg.T
    m = f.copy()
    cov = Fc.copy()
    cross = np.zeros((L_len, H, H))
    for t in range(L_len - 2, -1, -1):
        Jt = Fc[t] @ A.T @ np.linalg.inv(Ppreds[t + 1])
        m[t] = f[t] + Jt @ (m[t + 1] - preds[t + 1])
        cov[t] = Fc[t] + Jt @ (cov[t + 1] - Ppreds[t + 1]) @ Jt.T
        cross[t + 1] = cov[t + 1] @ Jt.T
    # entropy of the joint Gaussian q(h): chain rule, H[h_{L-1}] + sum_t H[h_t | h_{t+1}]
    ent = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * cov[-1])[1]
    for t in range(L_len - 1):
        Jt = Fc[t] @ A.T @ np.linalg.inv(Ppreds[t + 1])
        cond = Fc[t] - Jt @ Ppreds[t + 1] @ Jt.T
        ent += 0.5 * np.linalg.slogdet(2 * np.pi * np.e * cond)[1]
    return ReferencePosterior(m=m, cov=cov, cross=cross, log_z=float(log_z), entropy=float(ent))


def smooth(
    model: AugmentedLGSSM, v: np.ndarray, lengths: np.ndarray, *, merge_tol: float = 1e-13, steady_tol: float = 1e-13
) -> tuple[SharedCovariances, SmoothedMeans]:
    """Convenience wrapper: :func:`shared_covariances` then :func:`smoothed_means`.

    Args:
        model: the component batch.
        v: (N, T, V) padded observations.
        lengths: (N,) lengths.
        merge_tol, steady_tol: see :func:`shared_covariances`.

    Returns:
        (shared covariances, smoothed means).
    """
    shared = shared_covariances(model, lengths, merge_tol=merge_tol, steady_tol=steady_tol)
    return shared, smoothed_means(model, shared, v, lengths)
