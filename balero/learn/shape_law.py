"""The shape law of a template: what its members' movements look like, for recognising new recordings
(docs/math.md §18).

A time-indexed LGSSM follows its members' timing frame by frame, so a new performance of the same movement at
another tempo falls off it (docs/results.md §5, docs/bound-analysis.md §13.2). The shape law describes a template by
its members instead, in the manner of a probabilistic movement primitive: each recording of T frames is

    y_s = Phi(s / (T - 1)) w + e_s,     w ~ N(m_k, Sigma),     e_s a stationary AR(1) per dimension,

with Phi ``n_basis`` normalised Gaussian bumps on the phase [0, 1] (the phase clamped at 1 after the movement's
end), m_k the mean of template k's members' weights, Sigma their pooled spread (a factor analyser), and the
duration log-normal per template. The weights are integrated out exactly; a prefix of t frames is scored for every
candidate duration of a grid, and the durations are summed under each template's duration law. The AR(1)
residual makes consecutive frames' evidence what it is (correlated), instead of counting 200 frames a second as
200 independent looks.

Everything is in standardised units (the training frames' mean and scale per column); the statistics of a prefix
are sums over its frames per candidate duration, so a stream adds one frame at a time
(:func:`initial_stats`, :func:`add_frame`) and :func:`prefix_stats` computes the same sums at once. The streaming
recogniser also carries each frame into the inverse blocks and the few products with them that the evidence
needs (:func:`initial_evidence`, :func:`add_frame_evidence`, docs/math.md §18.5), so that reading its posterior
costs no product with the inverse blocks and one small factorisation per candidate. The
predicted rest is the conditional mean under a coarsened posterior (:func:`coarsened`, docs/math.md §18.4).

Notation: N training recordings, K templates, V observed dimensions, B basis functions, C candidate durations,
q factors. Weight vectors are laid out (V, B), dimension-major, so that the frame term is block diagonal.
"""

from __future__ import annotations

import bisect
import functools
from typing import NamedTuple

import numpy as np

from balero.learn.streaming import logsumexp  # scipy's without its per-call overhead (read every frame)

MAX_BASIS = 15
"""Basis functions per dimension, at most [choice, not tuned]: a bump per 1/14 of the movement; fewer for short
recordings (at most one per two frames of the shortest training recording, at least 2)."""

VARIANCE_KEPT = 0.99
"""Factors of the pooled spread: as many as explain this share of the members' deviations from their template's
mean; chosen from 0.8, 0.9, 0.95, 0.99 by leave-one-data-set-out on four data sets
(``benchmarks/shape_law_constants.py``, docs/math.md §18.2)."""

N_DURATIONS = 48
"""Candidate durations of the grid (log-spaced), as the phase recogniser's (docs/math.md §17.2)."""

DURATION_SPAN = 3.5
"""The grid covers every template's duration law to this many standard deviations (of log duration)."""

RIDGE = 1e-6
"""Ridge of the per-recording least-squares weights (standardised units); only keeps them defined."""


class ShapeData(NamedTuple):
    """What a model keeps of its training recordings for the shape law (docs/math.md §18.1).

    Attributes:
        weights: (N, V, B) each training recording's least-squares basis weights, standardised units.
        log_durations: (N,) log of each recording's number of frames.
        mean, scale: (V,) the standardisation of the training frames.
        rho: (V,) lag-1 autocorrelation of the residuals y - Phi w, pooled over the recordings.
        var: (V,) their variance.
    """

    weights: np.ndarray
    log_durations: np.ndarray
    mean: np.ndarray
    scale: np.ndarray
    rho: np.ndarray
    var: np.ndarray

    @property
    def n_basis(self) -> int:
        return int(self.weights.shape[2])

    def as_arrays(self) -> dict:
        return dict(shape_weights=self.weights, shape_log_durations=self.log_durations, shape_mean=self.mean,
                    shape_scale=self.scale, shape_rho=self.rho, shape_var=self.var)

    @classmethod
    def from_arrays(cls, arrays) -> "ShapeData":
        return cls(*(np.asarray(arrays[f"shape_{name}"], dtype=float) for name in
                     ("weights", "log_durations", "mean", "scale", "rho", "var")))


def n_basis_for(lengths) -> int:
    """Basis functions for recordings of these lengths (:data:`MAX_BASIS`, fewer for short ones)."""
    return int(min(MAX_BASIS, max(2, int(np.min(lengths)) // 2)))


def basis(n_basis: int, duration, frames) -> np.ndarray:
    """(len(frames), n_basis) the normalised Gaussian bumps at the frames' phases frames / (duration - 1), the phase
    clamped to [0, 1] (the last posture held after the end)."""
    frames = np.asarray(frames, dtype=float)
    z = np.clip(frames / np.maximum(np.asarray(duration, dtype=float) - 1.0, 1.0), 0.0, 1.0)
    centres, inv_width = _centres(int(n_basis))
    d = (z[..., None] - centres) * inv_width
    g = np.exp(-0.5 * d * d)
    g /= g.sum(axis=-1, keepdims=True)
    return g


BASIS_TABLE_MAX = 2 ** 22
"""Numbers a law's table of a stream's bases may hold (32 MiB); a longer grid computes each frame's bases anew."""


def _basis_at(n_basis: int, durations: np.ndarray, frame: int) -> np.ndarray:
    """(C, B) :func:`basis` at one frame for every candidate duration, read-only. A stream asks for it at every
    frame, so it is read from a table of every frame up to the longest duration (past it every phase is clamped to
    1 and the rows are the last one), computed once per grid (:func:`_basis_table`) and (B, C) in memory, the order
    a stream's products want."""
    table = _basis_table(n_basis, durations)
    if table is None:
        return basis(n_basis, durations, float(frame))
    return table[min(frame, table.shape[0] - 1)].T


def _basis_table(n_basis: int, durations: np.ndarray) -> np.ndarray | None:
    """(longest duration, B, C) the bases of every frame a stream can tell apart, read-only, or None where that
    would hold more than :data:`BASIS_TABLE_MAX` numbers. :func:`initial_evidence` builds it, so that no frame of
    a stream pays for it."""
    T = np.asarray(durations, dtype=np.float64)
    if int(np.max(T)) * int(n_basis) * T.size > BASIS_TABLE_MAX:
        return None
    return _basis_table_of(int(n_basis), T.tobytes())


@functools.lru_cache(maxsize=8)
def _basis_table_of(n_basis: int, durations: bytes) -> np.ndarray:
    T = np.frombuffer(durations)
    frames = np.arange(int(np.max(T)), dtype=float)  # from frame max(T) - 1 on, every phase is 1
    rows = np.ascontiguousarray(np.swapaxes(basis(n_basis, T[None, :], frames[:, None]), 1, 2))  # (frames, B, C)
    rows.setflags(write=False)  # shared by every caller of the cache
    return rows


@functools.lru_cache(maxsize=64)
def _centres(n_basis: int) -> tuple[np.ndarray, float]:
    """(the bumps' centres, read-only, 1 / their spacing): a stream asks for them every frame."""
    centres = np.linspace(0.0, 1.0, n_basis)
    centres.setflags(write=False)
    return centres, 1.0 / (centres[1] - centres[0])


def fit_shape_data(sequences, n_basis: int | None = None) -> ShapeData:
    """The per-recording weights and the residuals' AR(1) law of recordings in recorded units (list of (T_n, V))."""
    seqs = [np.asarray(s, dtype=float) for s in sequences]
    stacked = np.concatenate(seqs)
    mean = stacked.mean(axis=0)
    scale = stacked.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    B = n_basis_for([len(s) for s in seqs]) if n_basis is None else int(n_basis)
    weights, lag1, lag0, sq, count = [], 0.0, 0.0, 0.0, 0
    for s in seqs:
        z = (s - mean) / scale
        P = basis(B, len(z), np.arange(len(z)))
        w = np.linalg.solve(P.T @ P + RIDGE * np.eye(B), P.T @ z)  # (B, V)
        e = z - P @ w
        weights.append(w.T)
        lag1 = lag1 + np.sum(e[1:] * e[:-1], axis=0)
        lag0 = lag0 + np.sum(e[:-1] ** 2, axis=0)
        sq = sq + np.sum(e ** 2, axis=0)
        count += len(e)
    var = np.maximum(sq / count, 1e-12)
    # |rho| < 1 keeps the AR(1) stationary (a residual that never changes sign would give rho -> 1)
    rho = np.clip(np.divide(lag1, lag0, out=np.zeros_like(var), where=lag0 > 0), -0.999, 0.999)
    return ShapeData(weights=np.array(weights), log_durations=np.log([len(s) for s in seqs]), mean=mean,
                     scale=scale, rho=rho, var=var)


class ShapeLaw(NamedTuple):
    """The shape laws of K templates (docs/math.md §18.2): Sigma = U U^T + diag(psi), pooled.

    Attributes:
        means: (K, V, B) m_k.
        U: (V, B, q) factor loadings; psi: (V, B) unique variances.
        C: (V, B, q) Psi^-1 U chol(I + U^T Psi^-1 U)^-T, so that Sigma^-1 = Psi^-1 - C C^T.
        logdet_sigma: log |Sigma|.
        s_floor: 1 / the largest eigenvalue of I + U^T Psi^-1 U, a lower bound on every eigenvalue of
            I - C^T A^-1 C whatever the frames (:func:`evidence`).
        C_and_M: (V, B, q + K) C beside M_k = Sigma^-1 m_k (:func:`precision_means`): what a streamed frame
            multiplies by A^-1 u (:func:`add_frame_evidence`).
        mSm: (K,) m_k^T Sigma^-1 m_k.
        log_weights: (K,) log of each template's share of the training recordings.
        duration_mean: (K,) mean log duration; duration_sd: the pooled standard deviation of log duration.
        rho, var: (V,) the residual's AR(1) coefficient and variance.
        durations: (C,) the candidate durations (frames, increasing).
        log_duration_prior: (K, C) log p(T_c | k), normalised over the grid.
        mean, scale: (V,) the standardisation.
    """

    means: np.ndarray
    U: np.ndarray
    psi: np.ndarray
    C: np.ndarray
    logdet_sigma: float
    s_floor: float
    C_and_M: np.ndarray
    mSm: np.ndarray
    log_weights: np.ndarray
    duration_mean: np.ndarray
    duration_sd: float
    rho: np.ndarray
    var: np.ndarray
    durations: np.ndarray
    log_duration_prior: np.ndarray
    mean: np.ndarray
    scale: np.ndarray

    @property
    def n_templates(self) -> int:
        return int(self.means.shape[0])

    @property
    def n_basis(self) -> int:
        return int(self.means.shape[2])

    @property
    def obs_dim(self) -> int:
        return int(self.means.shape[1])


def _factor_analysis(deviations: np.ndarray, dof: float, random_state,
                     variance_kept: float = VARIANCE_KEPT) -> tuple[np.ndarray, np.ndarray]:
    """(U (F, q), psi (F,)) of the pooled spread of ``deviations`` (n, F), ``dof`` degrees of freedom."""
    from sklearn.decomposition import FactorAnalysis

    n, F = deviations.shape
    total = float(np.sum(deviations ** 2))
    floor = 1e-6 * max(total / max(dof * F, 1.0), 1e-12)
    if n < 2 or total <= 0:
        return np.zeros((F, 1)), np.full(F, max(floor, 1e-6))
    values = np.linalg.svd(deviations, compute_uv=False) ** 2
    q = int(np.searchsorted(np.cumsum(values) / values.sum(), variance_kept) + 1)
    q = max(1, min(q, n - 1, F - 1))
    fa = FactorAnalysis(n_components=q, random_state=random_state).fit(deviations)
    # the members' spread around their template's own mean: n deviations with n - dof means removed
    factor = n / max(dof, 1.0)
    return fa.components_.T * np.sqrt(factor), np.maximum(fa.noise_variance_ * factor, floor)


def shape_law(data: ShapeData, groups, n_groups: int, random_state=0, variance_kept: float = VARIANCE_KEPT,
              weights=None) -> ShapeLaw:
    """The shape laws of the templates ``groups`` (N,) (0..n_groups-1; every group needs a member);
    ``variance_kept`` sets the factors (:data:`VARIANCE_KEPT`); ``weights`` (n_groups,) the templates' prior
    weights (default: their shares of the recordings)."""
    groups = np.asarray(groups, dtype=np.int64)
    N, V, B = data.weights.shape
    counts = np.bincount(groups, minlength=n_groups)
    if np.any(counts == 0):
        raise ValueError(f"template {int(np.argmin(counts))} has no training recording: its shape law is undefined")
    flat = data.weights.reshape(N, V * B)
    means = np.array([flat[groups == k].mean(axis=0) for k in range(n_groups)])
    dof = N - n_groups
    if dof >= 2:
        dev = flat - means[groups]
    else:  # every template one recording: their spread around the mean of all of them stands for it
        dev, dof = flat - flat.mean(axis=0), N - 1
    U, psi = _factor_analysis(dev, dof, random_state, variance_kept)
    q = U.shape[1]
    inner = np.eye(q) + (U.T / psi) @ U
    L = np.linalg.cholesky(inner)
    C = np.linalg.solve(L, (U / psi[:, None]).T).T  # Psi^-1 U L^-T
    logdet_sigma = float(np.sum(np.log(psi)) + 2.0 * np.sum(np.log(np.diag(L))))
    m = means.reshape(n_groups, V * B)
    M = m / psi - (m @ C) @ C.T  # (K, V B) Sigma^-1 m_k = Psi^-1 m_k - C C^T m_k
    C_and_M = np.concatenate([C, M.T], axis=1).reshape(V, B, q + n_groups)
    mu_d = np.array([data.log_durations[groups == k].mean() for k in range(n_groups)])
    resid = data.log_durations - mu_d[groups]
    sd_d = float(np.sqrt(np.sum(resid ** 2) / dof)) if N - n_groups >= 2 else float(np.std(data.log_durations))
    sd_d = max(sd_d, 0.01)  # a duration law at least 1 % wide: the grid resolves it
    lo = float(np.min(mu_d)) - DURATION_SPAN * sd_d
    hi = float(np.max(mu_d)) + DURATION_SPAN * sd_d
    durations = np.unique(np.maximum(np.rint(np.exp(np.linspace(lo, hi, N_DURATIONS))), 2.0))
    logT = np.log(durations)
    # the log-normal's density at each candidate times the grid's spacing in log duration, normalised
    spacing = np.gradient(logT) if durations.size > 1 else np.ones(1)
    lp = -0.5 * ((logT[None] - mu_d[:, None]) / sd_d) ** 2 + np.log(spacing)[None]
    lp -= logsumexp(lp, axis=1, keepdims=True)
    prior = counts / N if weights is None else np.asarray(weights, dtype=float) / np.sum(weights)
    return ShapeLaw(means=means.reshape(n_groups, V, B), U=U.reshape(V, B, q), psi=psi.reshape(V, B),
                    C=C.reshape(V, B, q), logdet_sigma=logdet_sigma,
                    s_floor=float(1.0 / np.linalg.eigvalsh(inner)[-1]), C_and_M=C_and_M,
                    mSm=np.sum(m * M, axis=1), log_weights=np.log(prior),
                    duration_mean=mu_d, duration_sd=sd_d, rho=data.rho.copy(), var=data.var.copy(),
                    durations=durations, log_duration_prior=lp, mean=data.mean.copy(), scale=data.scale.copy())


# -- the statistics of a prefix, per candidate duration ---------------------------------------------------------


class PrefixStats(NamedTuple):
    """The sufficient statistics of a prefix of ``t`` frames under every candidate duration (docs/math.md §18.3).

    The whitened basis of column v at frame s >= 1 is phi_s - rho_v phi_{s-1}, so its outer products are kept as
    three sums that do not depend on the column, and assembled per column when asked (:func:`column_grams`).

    The three sums and ``g0`` depend on t and the candidates alone, not on the frames: a stream leaves them None
    (:func:`add_frame_evidence` never reads them) and :func:`with_grams` fills them in when a batch function needs
    them.

    Attributes:
        t: frames seen.
        g0: (C, B, B) phi_0 phi_0^T (the first frame's, before its factor 1 - rho_v^2); None in a stream's.
        s00, s01, s11: (C, B, B) sums over s >= 1 of phi_s phi_s^T, phi_s phi_{s-1}^T and phi_{s-1} phi_{s-1}^T;
            None in a stream's.
        r: (C, V, B) sum of phi~ y~ per column.
        yy: (V,) sum of y~^2 per column.
        last: (V,) the last frame seen, standardised (zeros before any).
        last_phi: (C, B) the bases at the last frame seen (in a stream's, a read-only view of the cached bases).
    """

    t: int
    g0: np.ndarray | None
    s00: np.ndarray | None
    s01: np.ndarray | None
    s11: np.ndarray | None
    r: np.ndarray
    yy: np.ndarray
    last: np.ndarray
    last_phi: np.ndarray


def _durations(law: ShapeLaw, durations) -> np.ndarray:
    return law.durations if durations is None else np.asarray(durations, dtype=float)


def initial_stats(law: ShapeLaw, durations=None) -> PrefixStats:
    T = _durations(law, durations)
    C, V, B = T.size, law.obs_dim, law.n_basis
    zero = np.zeros((C, B, B))
    return PrefixStats(t=0, g0=zero, s00=zero, s01=zero, s11=zero, r=np.zeros((C, V, B)), yy=np.zeros(V),
                       last=np.zeros(V), last_phi=np.zeros((C, B)))


_NO_GRAMS = dict(g0=None, s00=None, s01=None, s11=None)
"""A stream's statistics keep no sums of outer products (:class:`PrefixStats`)."""


def add_frame(law: ShapeLaw, stats: PrefixStats, z: np.ndarray, durations=None) -> PrefixStats:
    """The statistics after one more standardised frame z (V,)."""
    T = _durations(law, durations)
    z = np.array(z, dtype=float)
    phi = basis(law.n_basis, T, float(stats.t))  # (C, B)
    if stats.t == 0:  # the Prais-Winsten first frame: both scaled by sqrt(1 - rho^2)
        c = np.sqrt(1.0 - law.rho ** 2)
        phi_w = c[None, :, None] * phi[:, None, :]
        return stats._replace(t=1, r=phi_w * (c * z)[None, :, None], yy=(c * z) ** 2, last=z, last_phi=phi,
                              g0=phi[:, :, None] * phi[:, None, :])
    prev = stats.last_phi
    y = z - law.rho * stats.last  # (V,)
    phi_w = phi[:, None, :] - law.rho[None, :, None] * prev[:, None, :]  # (C, V, B)
    return stats._replace(t=stats.t + 1, r=stats.r + phi_w * y[None, :, None], yy=stats.yy + y ** 2, last=z,
                          last_phi=phi, s00=stats.s00 + phi[:, :, None] * phi[:, None, :],
                          s01=stats.s01 + phi[:, :, None] * prev[:, None, :],
                          s11=stats.s11 + prev[:, :, None] * prev[:, None, :])


def _stream_frame(law: ShapeLaw, stats: PrefixStats, z: np.ndarray):
    """:func:`add_frame` for a stream's statistics (no sums of outer products, r in (B, C, V) memory order:
    :func:`initial_evidence`), with what :func:`add_frame_evidence` reads of the frame: ((B, C, V) its whitened
    bases phi~, in that order, (V,) the whitened frame y~)."""
    z = np.array(z, dtype=float)
    phi = _basis_at(law.n_basis, law.durations, stats.t)  # (C, B), cached: read-only, and phi.T is C-contiguous
    if stats.t == 0:  # the Prais-Winsten first frame: both scaled by sqrt(1 - rho^2)
        c = np.sqrt(1.0 - law.rho ** 2)
        phi_w, y = phi.T[:, :, None] * c, c * z
    else:
        phi_w, y = phi.T[:, :, None] - stats.last_phi.T[:, :, None] * law.rho, z - law.rho * stats.last
    r = (stats.r.transpose(2, 0, 1) + phi_w * y).transpose(1, 2, 0)  # (C, V, B), still (B, C, V) in memory
    new = stats._replace(t=stats.t + 1, r=r, yy=stats.yy + y ** 2, last=z, last_phi=phi, **_NO_GRAMS)
    return new, phi_w, y  # no sums carried forward: stale ones would pass for current ones (with_grams)


def prefix_stats(law: ShapeLaw, Z: np.ndarray, durations=None) -> PrefixStats:
    """The statistics of the standardised frames Z (t, V) at once (equal to adding them one by one)."""
    T = _durations(law, durations)
    Z = np.asarray(Z, dtype=float)
    t = Z.shape[0]
    if t == 0:
        return initial_stats(law, T)
    P = basis(law.n_basis, T[:, None], np.arange(t)[None, :])  # (C, t, B)
    c = np.sqrt(1.0 - law.rho ** 2)
    Pw = np.empty((T.size, law.obs_dim, t, law.n_basis))  # (C, V, t, B) the whitened bases
    Pw[:, :, 0] = c[None, :, None] * P[:, None, 0]
    Pw[:, :, 1:] = P[:, None, 1:] - law.rho[None, :, None, None] * P[:, None, :-1]
    Yw = Z.T.copy()  # (V, t)
    Yw[:, 0] = c * Z[0]
    Yw[:, 1:] = Z.T[:, 1:] - law.rho[:, None] * Z.T[:, :-1]
    return PrefixStats(t, *_gram_sums(P), r=np.einsum("cvtb,vt->cvb", Pw, Yw), yy=np.sum(Yw ** 2, axis=1),
                       last=Z[-1].copy(), last_phi=P[:, -1].copy())


def _gram_sums(P: np.ndarray) -> tuple:
    """(g0, s00, s01, s11) of the bases P (C, t, B) of a prefix's frames."""
    cur, prev = P[:, 1:], P[:, :-1]
    return (P[:, 0, :, None] * P[:, 0, None, :], np.swapaxes(cur, 1, 2) @ cur, np.swapaxes(cur, 1, 2) @ prev,
            np.swapaxes(prev, 1, 2) @ prev)


def with_grams(law: ShapeLaw, stats: PrefixStats) -> PrefixStats:
    """``stats`` with its sums of outer products, computed from t where a stream left them out (a stream's
    statistics are on the law's own candidates)."""
    if stats.g0 is not None:
        return stats
    T = law.durations
    if stats.r.shape[0] != T.size:
        raise ValueError(f"statistics of {stats.r.shape[0]} candidates without their sums cannot be completed on "
                         f"the law's {T.size}")
    if stats.t == 0:
        zero = np.zeros((T.size, law.n_basis, law.n_basis))
        return stats._replace(g0=zero, s00=zero, s01=zero, s11=zero)
    P = basis(law.n_basis, T[:, None], np.arange(stats.t)[None, :])
    return stats._replace(**dict(zip(("g0", "s00", "s01", "s11"), _gram_sums(P))))


def column_grams(law: ShapeLaw, stats: PrefixStats) -> np.ndarray:
    """(C, V, B, B) sum over frames of phi~ phi~^T for every column (docs/math.md §18.3)."""
    stats = with_grams(law, stats)
    rho = law.rho[None, :, None, None]
    cross = stats.s01 + np.swapaxes(stats.s01, 1, 2)
    return ((1.0 - rho ** 2) * stats.g0[:, None] + stats.s00[:, None] - rho * cross[:, None]
            + rho ** 2 * stats.s11[:, None])


# -- the evidence and the posterior of the weights --------------------------------------------------------------


class PriorFactors(NamedTuple):
    """What the evidence of a prefix needs of A = Psi^-1 + G (per candidate and column, B x B), for c candidates
    (docs/math.md §18.3, §18.5): either assembled from a prefix's statistics (:func:`prior_factors`) or kept up to
    date frame by frame (:class:`RunningEvidence`). With r the prefix's statistic ``r`` over the innovations'
    variance (Phi~^T y~ / varsigma per column) and M_k = Sigma^-1 m_k (:func:`precision_means`):

    Attributes:
        Ainv: (c, V, B, B) A^-1.
        logdet_A: (c,) log |A| summed over the columns.
        h: (c, V, B) A^-1 r.
        rAr: (c,) r^T A^-1 r, summed over the columns.
        hCM: (c, q + K) [C, M]^T A^-1 r, summed over the columns.
        CtAinvCM: (c, q, q + K) C^T A^-1 [C, M], summed over the columns: C^T A^-1 C beside every C^T A^-1 M_k.
        MtAinvM: (c, K) M_k^T A^-1 M_k, summed over the columns.

    The posterior reads only log |A| and the last four, so that it costs no product with A^-1 (:func:`evidence`); h
    is kept for the stream's recursions (:func:`add_frame_evidence`).
    """

    Ainv: np.ndarray
    logdet_A: np.ndarray
    h: np.ndarray
    rAr: np.ndarray
    hCM: np.ndarray
    CtAinvCM: np.ndarray
    MtAinvM: np.ndarray


class _ResidualConstants(NamedTuple):
    s: np.ndarray  # (V,) the innovations' variance varsigma
    sd: np.ndarray  # (V,) its square root
    log_2pi_s: float  # sum_v log(2 pi varsigma_v)
    half_log_stationary: float  # sum_v log(1 - rho_v^2) / 2 (the first frame's Prais-Winsten factor)


def _residual_constants(law: ShapeLaw) -> _ResidualConstants:
    """What every streamed frame and read computes of the residual's law, once per law (keyed by its values: a
    coarsened law has its own)."""
    return _residual_constants_of(np.asarray(law.var, dtype=np.float64).tobytes(),
                                  np.asarray(law.rho, dtype=np.float64).tobytes())


@functools.lru_cache(maxsize=256)
def _residual_constants_of(var: bytes, rho: bytes) -> _ResidualConstants:
    var, rho = np.frombuffer(var), np.frombuffer(rho)
    s = var * (1.0 - rho ** 2)
    sd = np.sqrt(s)
    s.setflags(write=False)  # shared by every caller of the cache
    sd.setflags(write=False)
    return _ResidualConstants(s=s, sd=sd, log_2pi_s=float(np.sum(np.log(2.0 * np.pi * s))),
                              half_log_stationary=0.5 * float(np.sum(np.log(1.0 - rho ** 2))))


def precision_means(law: ShapeLaw) -> np.ndarray:
    """(V, B, K) M_k = Sigma^-1 m_k = Psi^-1 m_k - C C^T m_k: the templates' means through the prior precision
    (they do not depend on the residual's variance, so a coarsened law has the same)."""
    return law.C_and_M[..., law.C.shape[2]:]


def prior_factors(law: ShapeLaw, stats: PrefixStats, candidates=None) -> PriorFactors:
    """The :class:`PriorFactors` of a prefix's statistics, for ``candidates`` (indices; default all)."""
    if candidates is not None:
        idx = np.asarray(candidates)
        stats = with_grams(law, stats)
        stats = stats._replace(g0=stats.g0[idx], s00=stats.s00[idx], s01=stats.s01[idx], s11=stats.s11[idx],
                               r=stats.r[idx])
    s = _residual_constants(law).s
    G = column_grams(law, stats) / s[None, :, None, None]  # (C, V, B, B)
    A = G.copy()
    diag = np.arange(law.n_basis)
    A[:, :, diag, diag] += 1.0 / law.psi[None]
    LA = np.linalg.cholesky(A)  # (C, V, B, B); raises on a non-positive-definite block
    logdet_A = 2.0 * np.sum(np.log(np.diagonal(LA, axis1=-2, axis2=-1)), axis=(1, 2))  # (C,)
    Ainv = np.linalg.inv(A)  # small blocks (B x B), batched
    q = law.C.shape[2]
    AinvCM = Ainv @ law.C_and_M[None]  # (C, V, B, q + K)
    r = stats.r / s[None, :, None]
    h = (Ainv @ r[..., None])[..., 0]
    return PriorFactors(Ainv=Ainv, logdet_A=logdet_A, h=h, rAr=np.einsum("cvb,cvb->c", r, h),
                        hCM=np.einsum("cvb,vbj->cj", h, law.C_and_M),
                        CtAinvCM=np.einsum("vbd,cvbj->cdj", law.C, AinvCM),
                        MtAinvM=np.einsum("vbk,cvbk->ck", precision_means(law), AinvCM[..., q:]))


def candidate_loglik(law: ShapeLaw, stats: PrefixStats, with_weights: bool = False, candidates=None):
    """(K, C) log p(y_0..t-1 | T_c, k), the weights integrated out (docs/math.md §18.3); with ``with_weights``
    also (K, C, V, B) E[w | y, T_c, k]. ``candidates`` (indices) restricts the columns to those candidates."""
    return evidence(law, stats, prior_factors(law, stats, candidates), with_weights, candidates)


def evidence(law: ShapeLaw, stats: PrefixStats, f: PriorFactors, with_weights: bool = False, candidates=None):
    """:func:`candidate_loglik` from the :class:`PriorFactors` ``f`` of the ``candidates`` (indices or a slice;
    default all) of a prefix with statistics ``stats``.

    With b_k = r + M_k and P = Sigma^-1 + G = A - C C^T (docs/math.md §18.3),
    -2 log p(y | T_c, k) = const + log |Sigma| + log |P| + sum_v q_v / varsigma_v + m_k^T M_k - b_k^T P^-1 b_k,
    and by the Woodbury identity b^T P^-1 b = b^T A^-1 b + x^T (I - C^T A^-1 C)^-1 x with x = C^T A^-1 b: every
    term is one of ``f``'s, so a read costs one (q + K)-square Cholesky per candidate (:func:`_logdet_and_quadratic`)
    and no product of size V B."""
    K, V, B = law.means.shape
    rc = _residual_constants(law)
    s = rc.s
    t = stats.t
    const = -0.5 * t * rc.log_2pi_s + (rc.half_log_stationary if t else 0.0)
    yy = float((stats.yy / s).sum())
    n_c = f.rAr.shape[0]
    q = law.C.shape[2]
    # b^T A^-1 b = r^T A^-1 r + 2 M^T A^-1 r + M^T A^-1 M, and C^T A^-1 b = C^T A^-1 r + C^T A^-1 M
    bAb = f.rAr[:, None] + 2.0 * f.hCM[:, q:] + f.MtAinvM  # (c, K)
    W = f.CtAinvCM[..., :q]  # (c, q, q) C^T A^-1 C; S = I - W
    # x = C^T A^-1 r + C^T A^-1 M_k (c, q, K), formed inside the factorised matrix
    logdet_S, xSx = _logdet_and_quadratic(W, f.CtAinvCM[..., q:], law.s_floor, identity_minus=True,
                                          shift=f.hCM[:, :q])
    logdet_P = f.logdet_A + logdet_S
    quad = yy + law.mSm[None] - bAb - xSx
    ll = (const - 0.5 * (law.logdet_sigma + logdet_P[:, None] + quad)).T  # (K, C)
    if with_weights:
        # E[w | y, T_c, k] = P^-1 b_k = A^-1 (b_k + C S^-1 x_k): the only products with A^-1, on demand
        if candidates is not None and not isinstance(candidates, slice):
            candidates = np.asarray(candidates)
        r = (stats.r if candidates is None else stats.r[candidates]) / s[None, :, None]  # (c, V, B)
        x = f.hCM[:, :q, None] + f.CtAinvCM[..., q:]  # (c, q, K)
        corr = np.linalg.solve(np.eye(q) - W, x)  # (c, q, K) S^-1 x
        rhs = (r[..., None] + precision_means(law)[None]
               + (law.C.reshape(V * B, q) @ corr).reshape(n_c, V, B, K))
        w = f.Ainv @ rhs  # (c, V, B, K)
        return ll, np.moveaxis(w, -1, 0)
    return ll


def _logdet_and_quadratic(S: np.ndarray, x: np.ndarray, s_floor: float, identity_minus: bool = False,
                          shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """((c,) log |S|, (c, K) x_k^T S^-1 x_k) of c positive-definite S (q x q) whose eigenvalues are at least
    ``s_floor``, by one Cholesky factorisation of [[S, x], [x^T, D]] per candidate: its lower-left block is
    x^T L_S^-T whatever D, so its rows' squares sum to x_k^T S^-1 x_k. D = d I with d = 1 + 2 sum_k |x_k|^2 /
    s_floor keeps the matrix positive definite (D - x^T S^-1 x >= (d - sum_k |x_k|^2 / s_floor) I > 0); one d, with
    the sum over every candidate's x_k, serves them all (the rows read do not depend on D). One batched
    factorisation of (q + K)-square blocks costs a fraction of a factorisation and a batched solve. With
    ``identity_minus`` the first argument is W and S = I - W; with ``shift`` (c, q) every x_k is x_k + shift. Both
    are formed in the factorised matrix itself, without temporaries (a read does this at every frame)."""
    c, q, K = x.shape
    n = q + K
    # the factorisation reads the lower triangle only (numpy's documented contract): the upper one stays unset
    aug = np.empty((c, n, n))  # C-contiguous, so its reshapes below are views that write through
    if identity_minus:
        np.negative(S, out=aug[:, :q, :q])
        aug.reshape(c, n * n)[:, :q * (n + 1):n + 1] += 1.0
    else:
        aug[:, :q, :q] = S
    tail = aug[:, q:, :q]  # x^T
    if shift is None:
        tail[...] = np.swapaxes(x, 1, 2)
    else:
        np.add(np.swapaxes(x, 1, 2), shift[:, None, :], out=tail)
    aug[:, q:, q:] = 0.0
    # one d for every candidate, from the sum over all of them: at least each one's bound, and one number to write
    aug.reshape(c, n * n)[:, q * (n + 1)::n + 1] = 1.0 + (2.0 / s_floor) * np.einsum("ckq,ckq->", tail, tail)
    L = np.linalg.cholesky(aug)  # raises on an S that is not positive definite
    tail = L[:, q:, :q]
    logdet = 2.0 * np.log(L.reshape(c, n * n)[:, :q * (n + 1):n + 1]).sum(axis=1)  # the first q diagonal entries
    return logdet, np.einsum("ckq,ckq->ck", tail, tail)


# -- the evidence kept up to date frame by frame (the streaming recogniser) -------------------------------------


class RunningEvidence(NamedTuple):
    """A prefix's statistics and its :class:`PriorFactors` for every candidate, both kept up to date frame by
    frame: a frame adds one whitened basis vector per candidate and column to G, a rank-one change of A that the
    Sherman-Morrison formula and the matrix determinant lemma carry into A^-1 and log |A| (docs/math.md §18.5), so
    that reading the posterior needs no B x B factorisation.

    Only the candidates the movement can still have are kept: the durations increase, so they are those from
    ``first`` on (:func:`first_alive`), and a movement that has outlived a duration never returns to it.

    Attributes:
        stats: the :class:`PrefixStats` of every candidate (what the predicted rest and the batch functions take),
            without the sums of outer products (:func:`with_grams` computes them when asked).
        factors: the :class:`PriorFactors` of the candidates ``first``, ``first + 1``, ...
        first: the first candidate whose factors are kept.
    """

    stats: PrefixStats
    factors: PriorFactors
    first: int = 0

    @property
    def t(self) -> int:
        return self.stats.t


def initial_evidence(law: ShapeLaw) -> RunningEvidence:
    """The :class:`RunningEvidence` before any frame: A = Psi^-1, r = 0."""
    C = law.durations.size
    K, V, B = law.means.shape
    _basis_table(law.n_basis, law.durations)  # built here (once per grid), not in a frame
    # never read by the stream: the sums of outer products; r is kept (B, C, V) in memory, as the frame's bases
    stats = initial_stats(law)._replace(r=np.zeros((B, C, V)).transpose(1, 2, 0), **_NO_GRAMS)
    # A^-1 is kept candidate- and column-last in memory, (B, B, C, V), and handed out as its (C, V, B, B) view: a
    # frame's rank-one updates then run over contiguous rows of C V numbers, not over C V tiny B x B blocks
    Ainv = np.zeros((B, B, C, V))
    diag = np.arange(B)
    Ainv[diag, diag] = law.psi.T[:, None, :]
    M = precision_means(law)
    PsiCM = law.psi[..., None] * law.C_and_M  # (V, B, q + K) A^-1 [C, M]
    tile = lambda a: np.broadcast_to(a, (C,) + a.shape).copy()  # noqa: E731
    factors = PriorFactors(Ainv=Ainv.transpose(2, 3, 0, 1), logdet_A=np.full(C, -float(np.sum(np.log(law.psi)))),
                           h=np.zeros((C, V, B)), rAr=np.zeros(C), hCM=np.zeros((C, K + law.C.shape[2])),
                           CtAinvCM=tile(np.einsum("vbd,vbj->dj", law.C, PsiCM)),
                           MtAinvM=tile(np.einsum("vbk,vb,vbk->k", M, law.psi, M)))
    return RunningEvidence(stats=stats, factors=factors)


def add_frame_evidence(law: ShapeLaw, running: RunningEvidence, z: np.ndarray) -> RunningEvidence:
    """The :class:`RunningEvidence` after one more standardised frame z (V,); ``running`` is not modified.

    Per candidate and column the frame adds u u^T to A and u a to r, with u = phi~ / sqrt(varsigma) and
    a = y~ / sqrt(varsigma) (docs/math.md §18.5); with A^-1 u = Au and d = 1 + u^T A^-1 u, Sherman-Morrison gives
    A'^-1 = A^-1 - Au Au^T / d, and so h' = h + Au (a - u^T h) / d, and every product of A^-1 with a fixed matrix
    X changes by - (X^T Au)(Au^T X) / d."""
    new, phi_w, y_w = _stream_frame(law, running.stats, z)
    first = first_alive(law, new.t)  # the candidates the movement has now outlived are dropped
    f = PriorFactors(*(a[first - running.first:] for a in running.factors))  # views
    sd = _residual_constants(law).sd
    # in A^-1's memory order (B, B, c, V) (initial_evidence): the rank-one term of every block is u u^T
    Ainv = f.Ainv.transpose(2, 3, 0, 1)
    u = phi_w[:, first:] / sd  # (B, c, V), a new C-contiguous array
    Au = np.einsum("bdcv,dcv->bcv", Ainv, u)  # A is symmetric
    denom = 1.0 + np.einsum("bcv,bcv->cv", u, Au)  # (c, V)
    k = Au / denom
    new_Ainv = np.multiply(k[:, None], Au[None])  # one new array: a second temporary of this size costs more
    np.subtract(Ainv, new_Ainv, out=new_Ainv)
    a = y_w / sd  # (V,)
    h = f.h.transpose(2, 0, 1)  # (B, c, V) view
    e = a - np.einsum("bcv,bcv->cv", u, h)  # (c, V) the frame's innovation a - u^T h
    h = (h + k * e).transpose(1, 2, 0)
    q = law.C.shape[2]
    uCM = np.ascontiguousarray(np.swapaxes(Au.transpose(2, 1, 0) @ law.C_and_M, 0, 1))  # (c, V, q + K) Au^T [C, M]
    change = np.swapaxes(uCM[..., :q] / denom[..., None], 1, 2) @ uCM  # (c, q, q + K), one batched product
    uM = uCM[..., q:]
    e_d = e / denom
    # r'^T A'^-1 r' = r^T A^-1 r + a^2 - e^2 / d (the recursive least-squares identity), [C, M]^T h' = [C, M]^T h +
    # (Au^T [C, M]) e / d
    factors = PriorFactors(Ainv=new_Ainv.transpose(2, 3, 0, 1), logdet_A=f.logdet_A + np.log(denom).sum(axis=1),
                           h=h, rAr=f.rAr + (float(a @ a) - np.einsum("cv,cv->c", e, e_d)),
                           hCM=f.hCM + (e_d[:, None, :] @ uCM)[:, 0], CtAinvCM=f.CtAinvCM - change,
                           MtAinvM=f.MtAinvM - np.einsum("cvk,cvk,cv->ck", uM, uM, 1.0 / denom))
    return RunningEvidence(stats=new, factors=factors, first=first)


def _take_factors(f: PriorFactors, idx, with_inverse: bool) -> PriorFactors:
    """``f`` of the candidates ``idx``; A^-1, the largest, which only the weights' posterior reads, only
    ``with_inverse`` (None otherwise)."""
    return PriorFactors(*(None if name == "Ainv" and not with_inverse else a[idx] for name, a in zip(f._fields, f)))


def first_alive(law: ShapeLaw, t: int) -> int:
    """The first candidate a movement that has lasted t frames can still have: the durations increase, so those of
    :func:`alive` are the candidates from it on."""
    # bisect, not np.searchsorted: a stream asks at every frame, and for one number the pure-Python search is faster
    return min(bisect.bisect_left(law.durations, t), law.durations.size - 1)


def alive(law: ShapeLaw, t: int, durations=None) -> np.ndarray:
    """(C,) the candidates a movement that has lasted t frames can still have: T_c >= t (the longest if none)."""
    T = _durations(law, durations)
    ok = T >= t
    if not ok.any():
        ok = T == T.max()
    return ok


PRIOR_FLOOR = -40.0
"""Candidates whose duration prior is below exp(-40) for every template are not scored (their share of any sum is
below 1e-17)."""


def live_candidates(law: ShapeLaw, t: int) -> np.ndarray:
    """Indices of the candidates scored after t frames: those the movement can still have (:func:`alive`) that
    some template's duration law gives more than exp(:data:`PRIOR_FLOOR`)."""
    return _live(law, t)[0].copy()  # the cached array is shared


def _live(law: ShapeLaw, t: int) -> tuple[np.ndarray, slice | None]:
    """(:func:`live_candidates`, read-only; the same as a slice where they are a run, else None), cached per law
    and first live candidate (a stream asks at every frame)."""
    prior = np.asarray(law.log_duration_prior, dtype=np.float64)
    return _live_from(prior.tobytes(), prior.shape, first_alive(law, t))


@functools.lru_cache(maxsize=1024)
def _live_from(log_prior: bytes, shape: tuple, first: int) -> tuple[np.ndarray, slice | None]:
    ok = np.frombuffer(log_prior).reshape(shape)[:, first:].max(axis=0) > PRIOR_FLOOR
    idx = first + (np.flatnonzero(ok) if ok.any() else np.arange(ok.size))
    idx.setflags(write=False)  # shared by every caller of the cache
    run = slice(int(idx[0]), int(idx[-1]) + 1) if idx[-1] - idx[0] + 1 == idx.size else None
    return idx, run


def _joint(law: ShapeLaw, stats: PrefixStats, with_weights: bool = False):
    """(K, C) log p(y, T_c | k) with -inf for candidates not scored, and optionally the weights' posterior means
    of the scored ones (K, c, V, B) with their indices (an index array, or a slice for a stream's run of
    candidates). ``stats``: a :class:`PrefixStats` or a :class:`RunningEvidence` (of this law)."""
    idx, run = _live(law, stats.t)
    if isinstance(stats, RunningEvidence):
        local, cols = idx - stats.first, idx  # its factors start at its first candidate
        if run is not None:  # a run of candidates: views, no copies
            local, cols = slice(run.start - stats.first, run.stop - stats.first), run
        out = evidence(law, stats.stats, _take_factors(stats.factors, local, with_weights), with_weights, cols)
    else:
        cols = idx
        out = candidate_loglik(law, stats, with_weights, candidates=idx)
    ll, w = out if with_weights else (out, None)
    joint = np.full(law.log_duration_prior.shape, -np.inf)
    joint[:, cols] = ll + law.log_duration_prior[:, cols]
    return joint, w, cols


def template_loglik(law: ShapeLaw, stats: PrefixStats) -> tuple[np.ndarray, np.ndarray]:
    """((K,) log p(y_0..t-1, T >= t | k), (K, C) log q(T_c | y, k)) for a movement in progress (docs/math.md
    §18.3); before any frame (0, the duration prior). ``stats``: a :class:`PrefixStats` or a
    :class:`RunningEvidence`."""
    if stats.t == 0:
        return np.zeros(law.n_templates), law.log_duration_prior.copy()
    joint, total = _joint_and_total(law, stats)
    return total, joint - total[:, None]


def prefix_loglik(law: ShapeLaw, stats: PrefixStats) -> np.ndarray:
    """(K,) log p(y_0..t-1, T >= t | k): :func:`template_loglik`'s first half alone (what the posterior over
    templates reads at every frame)."""
    return np.zeros(law.n_templates) if stats.t == 0 else _joint_and_total(law, stats)[1]


def _joint_and_total(law: ShapeLaw, stats: PrefixStats) -> tuple[np.ndarray, np.ndarray]:
    """(:func:`_joint`'s (K, C), its sum over the scored candidates (K,)) of a prefix of at least one frame."""
    joint, _, idx = _joint(law, stats)
    return joint, _finite_logsumexp(joint[:, idx])


def _finite_logsumexp(a: np.ndarray) -> np.ndarray:
    """log sum exp over the last axis of finite values (the scored candidates): none of the care for -inf."""
    top = a.max(axis=-1)
    if not np.isfinite(top).all():  # a template no live candidate's prior reaches: the careful sum
        return logsumexp(a, axis=-1)
    return np.log(np.exp(a - top[..., None]).sum(axis=-1)) + top


def posterior(law: ShapeLaw, loglik: np.ndarray) -> np.ndarray:
    """(K,) q(k | y) from the templates' evidence and their weights."""
    lw = loglik + law.log_weights
    p = np.exp(lw - lw.max())
    return p / p.sum()


def ended_loglik(law: ShapeLaw, Z: np.ndarray) -> np.ndarray:
    """(K,) log p(y, T = t | k) of a whole standardised recording Z (t, V): its duration known."""
    t = Z.shape[0]
    stats = prefix_stats(law, Z, durations=np.array([float(t)]))
    lp = -0.5 * ((np.log(t) - law.duration_mean) / law.duration_sd) ** 2 - np.log(law.duration_sd * t)
    return candidate_loglik(law, stats)[:, 0] + lp - 0.5 * np.log(2 * np.pi)


COARSENING = 3.0
"""alpha of the predicted rest's coarsened posterior: a prefix of t frames weighs as its likelihood raised to
alpha / (alpha + t), about alpha independent frames however long it is (docs/math.md §18.4); chosen by
leave-one-data-set-out on five data sets (``benchmarks/rest_coarsening.py``, recomputed by
``tests/learn/test_shape_law.py``)."""


def coarsened(law: ShapeLaw, t: int, coarsening: float | None = COARSENING) -> ShapeLaw:
    """The law whose likelihood of a prefix of t frames is ``law``'s raised to beta = alpha / (alpha + t): the
    residual's innovations widened by 1 / beta (the statistics of a prefix do not depend on them). ``coarsening``
    None or inf (or t = 0) returns ``law``.

    Raises:
        ValueError: ``coarsening`` is not a positive number or None.
    """
    alpha = check_coarsening(coarsening)
    if alpha is None or t == 0:
        return law
    return law._replace(var=law.var * (alpha + t) / alpha)


def check_coarsening(coarsening) -> float | None:
    """``coarsening`` as a float alpha, or None for the exact posterior (None or inf).

    Raises:
        ValueError: not a positive number or None.
    """
    if coarsening is None:
        return None
    if isinstance(coarsening, (bool, np.bool_, str, bytes)):  # float() would take True as 1 and "3" as 3
        coarsening = np.nan
    try:
        alpha = float(coarsening)
    except (TypeError, ValueError):
        alpha = np.nan
    if not alpha > 0:  # also NaN
        raise ValueError(f"coarsening must be a positive number (or None for the exact posterior), got "
                         f"{coarsening!r}")
    return None if np.isinf(alpha) else alpha


def predict_rest(law: ShapeLaw, stats: PrefixStats, n_frames: int, templates=None,
                 coarsening: float | None = COARSENING) -> np.ndarray:
    """(k, n_frames, V) E[y_t .. y_t+n-1 | y_0..t-1, k] in recorded units (docs/math.md §18.4): under each
    candidate duration the posterior mean movement plus the last residual decaying by the AR(1), mixed by
    q(T_c | y, k). The weights' and the duration's posterior are the coarsened ones (:func:`coarsened`, alpha
    :data:`COARSENING`); ``coarsening=None`` gives the model's exact conditional mean."""
    scored = stats  # a RunningEvidence's factors are the exact law's: a coarsened law reassembles its own
    if isinstance(stats, RunningEvidence):
        stats = stats.stats
        if check_coarsening(coarsening) is not None:
            scored = stats
    law = coarsened(law, stats.t, coarsening)
    idx = np.arange(law.n_templates) if templates is None else np.asarray(templates, dtype=np.int64)
    V = law.obs_dim
    n_frames = int(n_frames)
    s = stats.t + np.arange(n_frames)
    T = law.durations
    if stats.t == 0:
        idx_c = np.arange(T.size)
        w = np.broadcast_to(law.means[:, None], (law.n_templates, T.size) + law.means.shape[1:])
        log_q = law.log_duration_prior
        residual = np.zeros((law.n_templates, T.size, V))
    else:
        joint, w, idx_c = _joint(law, scored, with_weights=True)
        log_q = (joint - logsumexp(joint, axis=1, keepdims=True))[:, idx_c]
        residual = stats.last[None, None] - np.einsum("cb,kcvb->kcv", stats.last_phi[idx_c], w)
    P = basis(law.n_basis, T[idx_c, None], s[None, :])  # (c, n, B)
    decay = law.rho[None, :] ** (np.arange(1, n_frames + 1)[:, None])  # (n, V)
    out = np.zeros((idx.size, n_frames, V))
    for row, k in enumerate(idx):
        q = np.exp(log_q[k])
        keep = np.nonzero(q > 1e-10)[0]
        path = np.einsum("cnb,cvb->cnv", P[keep], w[k][keep]) + residual[k][keep][:, None] * decay[None]
        out[row] = np.einsum("c,cnv->nv", q[keep] / q[keep].sum(), path)
    return out * law.scale + law.mean
