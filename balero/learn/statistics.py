"""r-weighted sufficient statistics of q(h) for the q(Theta) update (docs/math.md §3, §9).

The means part of each component is a sum over all (t, n) pairs of products of r-weighted means, restricted to
the sequences with r_nk > 0 (after a few iterations almost every r_nk underflows to exactly 0, so this costs
about one component's worth per sequence). It runs as small GEMMs over blocks of ~100 (t, n) rows, chunk by
chunk so that the weighted means stay in cache (see :func:`_sum_of_products`). The covariance part uses the
per-length sums of :class:`~balero.learn.smoother.SharedCovariances`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from balero.learn.parameters import SufficientStatistics
from balero.learn.smoother import _buffer
from balero.learn.threads import run_interleaved


GEMM_ROWS = 100  # rows (sequence, time pairs) per small GEMM of the statistics, at least
CHUNK_ROWS = 4096  # rows per chunk, whose weighted means (~1 MB at H=35) stay in cache


def _sum_of_products(left: np.ndarray, right: np.ndarray, b: int, out: np.ndarray) -> np.ndarray:
    """sum_t left_t' right_t for left (L, n, P), right (L, n, Q), as GEMMs over blocks of ``b`` time steps.

    ``out`` receives the per-block products (L // b, P, Q) first. OpenBLAS ran such GEMMs with inner dimension
    ~100-200 at ~50 GFLOP/s here, against ~25 for one GEMM with inner dimension L*n (and ~1 with its two threads
    on that shape), hence the blocks.
    """
    L, n, P = left.shape
    nb, rem = divmod(L, b)
    res = np.zeros((P, right.shape[2]))
    if nb:
        lb = np.swapaxes(left[: nb * b].reshape(nb, b * n, P), 1, 2)
        res += np.matmul(lb, right[: nb * b].reshape(nb, b * n, -1), out=out[:nb]).sum(axis=0)
    if rem:
        res += left[nb * b :].reshape(rem * n, P).T @ right[nb * b :].reshape(rem * n, -1)
    return res


def _weighted_products(mk: np.ndarray, v1: np.ndarray, w: np.ndarray, workspace: dict | None):
    """The means part of the statistics of one component: products of diag(w)-weighted means, summed over (t, n).

    Args:
        mk: (T, n, H) C-contiguous means (zero past each length).
        v1: (T, n, V + 1) C-contiguous [v_t, 1] (v zero-padded).
        w: (n,) positive weights.
        workspace: optional dict for scratch buffers.

    Returns:
        (sum_t m_t' W m_t (H, H), sum_{t>=1} m_t' W m_{t-1} (H, H), sum_t v_t' W m_t (V, H), sum_n w_n m_tn (T, H)).
    """
    T, n, H = mk.shape
    V = v1.shape[2] - 1
    if n == 0:
        return np.zeros((H, H)), np.zeros((H, H)), np.zeros((V, H)), np.zeros((T, H))
    b = -(-GEMM_ROWS // n)  # time steps per GEMM
    Lc = max(1, CHUNK_ROWS // (n * b)) * b  # time steps per chunk, a multiple of b
    W = np.zeros((H, H))
    X = np.zeros((H, H))
    C = np.zeros((V + 1, H))
    sm = np.empty((T, H))
    Lc = min(Lc, T)
    Y_buf = _buffer(workspace, "stats_Y", (Lc, n, H))
    P_buf = _buffer(workspace, "stats_P", (-(-Lc // b), H, H))
    C_buf = _buffer(workspace, "stats_C", (-(-Lc // b), V + 1, H))
    for t0 in range(0, T, Lc):
        t1 = min(T, t0 + Lc)
        Y = np.multiply(mk[t0:t1], w[None, :, None], out=Y_buf[: t1 - t0])  # (L, n, H) weighted means
        W += _sum_of_products(mk[t0:t1], Y, b, P_buf)
        C += _sum_of_products(v1[t0:t1], Y, b, C_buf)
        if b == 1:  # the rows of ones gave sum_n w_n m_tn
            sm[t0:t1] = C_buf[: t1 - t0, V]
        else:
            sm[t0:t1] = Y.sum(axis=1)
        s0 = max(t0, 1)  # cross terms of t >= 1
        if s0 < t1:
            X += _sum_of_products(Y[s0 - t0 :], mk[s0 - 1 : t1 - 1], b, P_buf)
    return 0.5 * (W + W.T), X, C[:V], sm


class CovarianceSums(NamedTuple):
    """Per-length, per-component sums of smoothed covariances (from the smoother, or the initialisation).

    Attributes:
        sum_cov: (G, K, H, H) sum_t Sigma_t.
        sum_cross: (G, K, H, H) sum_{t>=2} Cov(h_t, h_{t-1}).
        cov_first: (G, K, H, H) Sigma_1.
        cov_last: (G, K, H, H) Sigma_T.
    """

    sum_cov: np.ndarray
    sum_cross: np.ndarray
    cov_first: np.ndarray
    cov_last: np.ndarray


class SequenceData(NamedTuple):
    """Standardised training data, sorted by length (longest first), time-major and zero-padded.

    Attributes:
        v: (T, N, V) observations.
        lengths: (N,) lengths, non-increasing.
        group: (N,) index of each sequence's length in ``unique_lengths``.
        unique_lengths: (G,) distinct lengths, ascending.
        alive: (T, N) bool, t < lengths[n].
        v_sq: (N, V) sum_t v_t^2 per sequence.
    """

    v: np.ndarray
    lengths: np.ndarray
    group: np.ndarray
    unique_lengths: np.ndarray
    alive: np.ndarray
    v_sq: np.ndarray


def make_sequence_data(v: np.ndarray, lengths: np.ndarray) -> SequenceData:
    """Build :class:`SequenceData` from (T, N, V) zero-padded, length-sorted observations."""
    lengths = np.asarray(lengths, dtype=np.int64)
    if np.any(np.diff(lengths) > 0):
        raise ValueError("sequences must be sorted by length, longest first")
    unique_lengths = np.unique(lengths)
    T = v.shape[0]
    alive = np.arange(T)[:, None] < lengths[None, :]
    return SequenceData(
        v=v,
        lengths=lengths,
        group=np.searchsorted(unique_lengths, lengths),
        unique_lengths=unique_lengths,
        alive=alive,
        v_sq=np.sum(v**2, axis=0),
    )


def sufficient_statistics(
    r: np.ndarray,
    m: np.ndarray,
    data: SequenceData,
    cov: CovarianceSums,
    m_shared: bool = False,
    workspace: dict | None = None,
    n_threads: int = 1,
) -> SufficientStatistics:
    """Statistics of docs/math.md §3 for every component.

    Args:
        r: (N, K) responsibilities.
        m: (K, T, N, H) smoothed means (zero past each length), or (T, N, H) shared by all components when
            ``m_shared`` (the initialisation).
        data: the training data.
        cov: covariance sums for the same K components.
        m_shared: see ``m``.
        workspace: optional dict in which scratch buffers are kept between calls.
        n_threads: components are split over this many threads (numpy releases the GIL in its GEMMs); the
            results do not depend on it.

    Returns:
        :class:`SufficientStatistics` with K components.
    """
    N, K = r.shape
    T, _, V = data.v.shape
    H = m.shape[-1]
    G = data.unique_lengths.size
    onehot = np.zeros((N, G))
    onehot[np.arange(N), data.group] = 1.0
    w_group = onehot.T @ r  # (G, K) responsibility mass per length
    last_idx = data.lengths - 1
    varying = data.lengths[-1] < T  # some sequence ends before T
    v1 = _buffer(workspace, "stats_v1", (T, N, V + 1))
    v1[:, :, :V] = data.v
    v1[:, :, V] = 1.0
    results = [None] * K

    def one(k, ws):
        mk = m if m_shared else m[k]
        w = r[:, k]
        idx = np.nonzero(w > 0)[0]
        full = idx.size == N
        wi = w[idx]
        m_sub = mk if full else mk[:, idx]
        W_B, cross, C_B, sm = _weighted_products(m_sub, v1 if full else v1[:, idx], wi, ws)
        m_last = mk[last_idx[idx], idx]  # (n, H)
        m_first = mk[0, idx]
        last_outer = (m_last * wi[:, None]).T @ m_last
        first_outer = (m_first * wi[:, None]).T @ m_first
        sm_prev = np.zeros((T, H))
        sm_prev[1:] = sm[:-1]  # the sequences that reach t - 1 reach t too, except those of length t
        r_t = np.full(T, wi.sum())
        if varying:
            # At a step t where sequences of length t end (t = 1..T-1), sum the ones that go on directly; never
            # sm[t - 1] minus the ending ones: where those carry almost all the weight, that difference is their
            # rounding error (1e-16 of their sum, or exactly 0), not the remainder of size r_t, and mu_t = drive / r_t
            # is then wrong, up to 1e117 on JapaneseVowels (docs/math.md §6, precision).
            steps = np.unique(data.lengths[idx])
            steps = steps[steps < T]
            reach = data.alive[steps][:, idx] * wi[None, :]  # (S, n): w_n where sequence n reaches t
            sm_prev[steps] = np.matmul(reach[:, None, :], m_sub[steps - 1])[:, 0]
            r_t = (data.alive[:, idx] * wi[None, :]).sum(axis=1)
        wg = w_group[:, k]
        results[k] = dict(
            W_B=W_B + np.einsum("g,gij->ij", wg, cov.sum_cov[:, k]),
            cross=cross + np.einsum("g,gij->ij", wg, cov.sum_cross[:, k]),
            last_outer=last_outer + np.einsum("g,gij->ij", wg, cov.cov_last[:, k]),
            first_outer=first_outer + np.einsum("g,gij->ij", wg, cov.cov_first[:, k]),
            sm=sm,
            sm_prev=sm_prev,
            r_t=r_t,
            C_B=C_B,
            d_B=w @ data.v_sq,
            s_1=m_first.T @ wi,
            R=w.sum(),
            n_A=w @ (data.lengths - 1),
            n_B=w @ data.lengths,
        )

    run_interleaved(one, K, n_threads, workspace, "stats_thread")
    return SufficientStatistics(**{name: np.asarray([res[name] for res in results]) for name in SufficientStatistics._fields})
