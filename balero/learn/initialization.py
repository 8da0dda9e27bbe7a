"""Initial hidden moments and responsibilities of a restart (docs/math.md §9, Initialisation [choice])."""

from __future__ import annotations

import numpy as np

from balero.learn.statistics import CovarianceSums, SequenceData

INITIAL_HIDDEN_VARIANCE = 0.01  # docs/math.md §9: Sigma_t = 0.01 I, Cov(h_t, h_{t-1}) = 0
# Given labels start q(z^n) at this weight on the label, the rest spread evenly: nearly hard, so the first q(Theta)
# is each labelled group's own fit, yet no component starts with exactly zero mass.
LABEL_INIT_WEIGHT = 0.999


def delay_embedding_moments(data: SequenceData, hidden_dim: int) -> tuple[np.ndarray, CovarianceSums]:
    """Hidden pseudo-means from whitened PCA of delay embeddings [v_t; ...; v_{t-L+1}], L = ceil(H/V) + 1.

    Before the start of a sequence the embedding repeats v_1.

    Args:
        data: the training data.
        hidden_dim: H.

    Returns:
        (m (T, N, H) zero past each length, covariance sums for one component, broadcastable over K).
    """
    T, N, V = data.v.shape
    H = hidden_dim
    lags = int(np.ceil(H / V)) + 1
    idx = np.maximum(np.arange(T)[:, None] - np.arange(lags)[None, :], 0)  # (T, lags)
    emb = data.v[idx]  # (T, lags, N, V)
    emb = np.transpose(emb, (0, 2, 1, 3)).reshape(T, N, lags * V)
    rows = emb[data.alive]
    mean = rows.mean(axis=0)
    cov = np.cov(rows - mean, rowvar=False).reshape(lags * V, lags * V)
    evals, evecs = np.linalg.eigh(cov)
    top = np.argsort(evals)[::-1][:H]
    scale = np.sqrt(np.maximum(evals[top], 1e-6 * max(float(evals.max()), 1e-12)))
    m = ((emb - mean) @ evecs[:, top]) / scale
    m[~data.alive] = 0.0
    G = data.unique_lengths.size
    eye = INITIAL_HIDDEN_VARIANCE * np.eye(H)
    sums = CovarianceSums(
        sum_cov=data.unique_lengths[:, None, None, None] * eye[None, None],
        sum_cross=np.zeros((G, 1, H, H)),
        cov_first=np.broadcast_to(eye, (G, 1, H, H)).copy(),
        cov_last=np.broadcast_to(eye, (G, 1, H, H)).copy(),
    )
    return m, sums


def sequence_features(data: SequenceData, n_points: int = 32) -> np.ndarray:
    """Per-sequence features for k-means: the time-resampled trajectory and the lag-0/lag-1 covariances.

    Each of the three blocks is scaled to unit mean variance, so that both the shape of a movement (what
    distinguishes Balero styles) and its dynamics (what distinguishes LGSSMs) count.

    Returns:
        (N, n_points*V + 2*V*V) features.
    """
    T, N, V = data.v.shape
    blocks = [[], [], []]
    grid = np.linspace(0.0, 1.0, n_points)
    for n in range(N):
        L = data.lengths[n]
        x = data.v[:L, n]
        tt = np.linspace(0.0, 1.0, L)
        blocks[0].append(np.concatenate([np.interp(grid, tt, x[:, j]) for j in range(V)]))
        xc = x - x.mean(axis=0)
        blocks[1].append((xc.T @ xc / L).ravel())
        blocks[2].append((xc[1:].T @ xc[:-1] / (L - 1)).ravel())
    feats = []
    for b in blocks:
        b = np.asarray(b)
        b = b - b.mean(axis=0)
        s = np.sqrt(np.mean(np.var(b, axis=0)))
        feats.append(b / s if s > 0 else b)
    return np.hstack(feats)


def kmeans_labels(X: np.ndarray, n_clusters: int, rng: np.random.Generator, n_iter: int = 25) -> np.ndarray:
    """k-means++ seeding followed by Lloyd iterations.

    Args:
        X: (N, D) features.
        n_clusters: K <= N.
        rng: random generator.
        n_iter: Lloyd iterations.

    Returns:
        (N,) labels in 0..K-1.
    """
    N = X.shape[0]
    centres = [X[rng.integers(N)]]
    d2 = np.sum((X - centres[0]) ** 2, axis=1)
    for _ in range(1, n_clusters):
        total = d2.sum()
        i = rng.choice(N, p=d2 / total) if total > 0 else rng.integers(N)
        centres.append(X[i])
        d2 = np.minimum(d2, np.sum((X - X[i]) ** 2, axis=1))
    C = np.array(centres)
    labels = np.zeros(N, dtype=np.int64)
    for _ in range(n_iter):
        dist = np.sum((X[:, None, :] - C[None]) ** 2, axis=2)
        labels = np.argmin(dist, axis=1)
        for k in range(n_clusters):
            if np.any(labels == k):
                C[k] = X[labels == k].mean(axis=0)
    return labels


def initial_responsibilities(
    data: SequenceData, n_components: int, method, rng: np.random.Generator
) -> np.ndarray:
    """Initial q(z).

    Args:
        data: the training data.
        n_components: K.
        method: ``"kmeans"`` (k-means++ on :func:`sequence_features`, softened to 0.9 one-hot + 0.1/K),
            ``"kmeans10"`` (the same from :func:`best_kmeans_labels`),
            ``"random"`` (a Dirichlet(1) draw per sequence) or an (N,) integer array of labels < K in the order
            of ``data`` (``LABEL_INIT_WEIGHT`` on the label, the rest spread evenly).
        rng: random generator.

    Returns:
        (N, K) responsibilities.
    """
    N = data.lengths.size
    if isinstance(method, np.ndarray):
        return _softened_one_hot(method, n_components, LABEL_INIT_WEIGHT, 1.0 - LABEL_INIT_WEIGHT)
    if method == "random":
        return rng.dirichlet(np.ones(n_components), size=N)
    X = sequence_features(data)
    labels = best_kmeans_labels(X, n_components, rng) if method == "kmeans10" else kmeans_labels(X, n_components, rng)
    return _softened_one_hot(labels, n_components, 0.9, 0.1)


def best_kmeans_labels(X: np.ndarray, n_clusters: int, rng: np.random.Generator, n_starts: int = 10) -> np.ndarray:
    """scikit-learn's k-means: ``n_starts`` k-means++ seedings, each run to convergence, the lowest inertia kept
    (``init_params="kmeans10"``); seeded from ``rng``."""
    from sklearn.cluster import KMeans

    km = KMeans(n_clusters, n_init=n_starts, random_state=int(rng.integers(2**31 - 1))).fit(X)
    return km.labels_.astype(np.int64)


def _softened_one_hot(labels: np.ndarray, n_components: int, weight: float, spread: float) -> np.ndarray:
    """(N, K) responsibilities: ``weight`` on each sequence's label plus ``spread`` shared evenly over all K
    (``weight + spread = 1``; both given, since ``1 - 0.9`` is not ``0.1`` in floating point)."""
    r = np.full((labels.size, n_components), spread / n_components)
    r[np.arange(labels.size), labels] += weight
    return r
