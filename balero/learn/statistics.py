"""r-weighted sufficient statistics of q(h) for the q(Theta) update (MATH.md §3, §9).

The means part is one GEMM per component over all (t, n) pairs, restricted to the sequences with r_nk > 0 (after
a few iterations almost every r_nk underflows to exactly 0, so this costs about one component's worth per
sequence). The covariance part uses the per-length sums of :class:`~balero.learn.smoother.SharedCovariances`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import blas

from balero.learn.parameters import SufficientStatistics
from balero.learn.smoother import _buffer


def _gram(X: np.ndarray) -> np.ndarray:
    """X' X for a tall (M, H) C-contiguous X, through BLAS syrk on the F-ordered view X' (no copy).

    numpy's ``X.T @ X`` on such tall-skinny operands ran 10x slower here (2 GFLOP/s).
    """
    U = blas.dsyrk(1.0, X.T, trans=0)
    return np.triu(U) + np.triu(U, 1).T


def _cross(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """sum_t X_t' Y_t for X (T, n, P), Y (T, n, Q): one small gemm per t (steadier here than one tall gemm)."""
    return np.sum(np.swapaxes(X, 1, 2) @ Y, axis=0)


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
) -> SufficientStatistics:
    """Statistics of MATH.md §3 for every component.

    Args:
        r: (N, K) responsibilities.
        m: (K, T, N, H) smoothed means (zero past each length), or (T, N, H) shared by all components when
            ``m_shared`` (the initialisation).
        data: the training data.
        cov: covariance sums for the same K components.
        m_shared: see ``m``.
        workspace: optional dict in which scratch buffers are kept between calls.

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
    out = {name: [] for name in SufficientStatistics._fields}
    last_idx = data.lengths - 1
    for k in range(K):
        mk = m if m_shared else m[k]
        w = r[:, k]
        idx = np.nonzero(w > 0)[0]
        sw = np.sqrt(w[idx])
        full = idx.size == N
        X = np.multiply(mk if full else mk[:, idx], sw[None, :, None], out=_buffer(workspace, "X", (T, idx.size, H)))
        Xf = X.reshape(-1, H)
        W_B = _gram(Xf)
        cross = _cross(X[1:], X[:-1])
        m_last = mk[last_idx[idx], idx]  # (n, H)
        m_first = mk[0, idx]
        last_outer = (m_last * w[idx, None]).T @ m_last
        first_outer = (m_first * w[idx, None]).T @ m_first
        wt = data.alive[:, idx] * w[idx][None, :]  # (T, n)
        sm = np.einsum("tn,tnh->th", wt, mk[:, idx])
        sm_prev = np.zeros((T, H))
        sm_prev[1:] = np.einsum("tn,tnh->th", wt[1:], mk[:-1, idx])
        Vw = np.multiply(
            data.v if full else data.v[:, idx], sw[None, :, None], out=_buffer(workspace, "Vw", (T, idx.size, V))
        )
        C_B = _cross(Vw, X)
        wg = w_group[:, k]
        out["W_B"].append(W_B + np.einsum("g,gij->ij", wg, cov.sum_cov[:, k]))
        out["cross"].append(cross + np.einsum("g,gij->ij", wg, cov.sum_cross[:, k]))
        out["last_outer"].append(last_outer + np.einsum("g,gij->ij", wg, cov.cov_last[:, k]))
        out["first_outer"].append(first_outer + np.einsum("g,gij->ij", wg, cov.cov_first[:, k]))
        out["sm"].append(sm)
        out["sm_prev"].append(sm_prev)
        out["r_t"].append(wt.sum(axis=1))
        out["C_B"].append(C_B)
        out["d_B"].append(w @ data.v_sq)
        out["s_1"].append(m_first.T @ w[idx])
        out["R"].append(w.sum())
        out["n_A"].append(w @ (data.lengths - 1))
        out["n_B"].append(w @ data.lengths)
    return SufficientStatistics(**{name: np.asarray(vals) for name, vals in out.items()})
