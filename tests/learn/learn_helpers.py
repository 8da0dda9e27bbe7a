"""Helpers for the learner tests: random augmented LGSSMs and the dense joint-Gaussian brute force."""

import numpy as np

from balero.learn.smoother import LOG_2PI, AugmentedLGSSM


def random_model(rng: np.random.Generator, K: int, T: int, H: int, V: int) -> AugmentedLGSSM:
    """A random component batch with a stable A, non-zero mu_t and random PSD corrections."""
    A = rng.normal(size=(K, H, H))
    A *= 0.9 / np.max(np.abs(np.linalg.eigvals(A)), axis=1)[:, None, None]
    X = rng.normal(size=(K, H, H))
    Y = rng.normal(size=(K, H, H))
    return AugmentedLGSSM(
        A=A,
        B=rng.normal(size=(K, V, H)),
        Q=rng.uniform(0.5, 3.0, size=(K, H)),
        R=rng.uniform(0.5, 3.0, size=(K, V)),
        P1=rng.uniform(0.5, 3.0, size=(K, H)),
        m1=rng.normal(size=(K, H)),
        mu=rng.normal(size=(K, T, H)),
        S_A=0.1 * X @ np.swapaxes(X, 1, 2) + 0.05 * np.eye(H),
        S_B=0.1 * Y @ np.swapaxes(Y, 1, 2) + 0.05 * np.eye(H),
    )


def dense_joint(model: AugmentedLGSSM, v: np.ndarray, k: int):
    """Dense Gaussian over h_{0:L-1} of the unnormalised density p~(v, h) (smoother module docstring).

    Returns:
        (mean (L, H), covariance (L*H, L*H), log Z).
    """
    A, B, Q, R, P1, m1 = (x[k] for x in model[:6])
    mu, S_A, S_B = model.mu[k], model.S_A[k], model.S_B[k]
    L, V = v.shape
    H = A.shape[0]
    Lam = np.zeros((L * H, L * H))
    eta = np.zeros(L * H)
    c = 0.0

    def blk(i):
        return slice(i * H, (i + 1) * H)

    Lam[blk(0), blk(0)] += np.diag(P1)
    eta[blk(0)] += P1 * m1
    c += -0.5 * m1 @ (P1 * m1) + 0.5 * np.sum(np.log(P1)) - 0.5 * H * LOG_2PI
    Qm = np.diag(Q)
    for t in range(1, L):
        # -1/2 (h_t - A h_{t-1} - mu_t)' Q (...)
        Lam[blk(t), blk(t)] += Qm
        Lam[blk(t - 1), blk(t - 1)] += A.T @ Qm @ A
        Lam[blk(t), blk(t - 1)] -= Qm @ A
        Lam[blk(t - 1), blk(t)] -= A.T @ Qm
        eta[blk(t)] += Qm @ mu[t]
        eta[blk(t - 1)] -= A.T @ Qm @ mu[t]
        c += -0.5 * mu[t] @ Qm @ mu[t] + 0.5 * np.sum(np.log(Q)) - 0.5 * H * LOG_2PI
    for t in range(L):
        Lam[blk(t), blk(t)] += B.T @ np.diag(R) @ B + S_B + (S_A if t < L - 1 else 0.0)
        eta[blk(t)] += B.T @ (R * v[t])
        c += -0.5 * v[t] @ (R * v[t]) + 0.5 * np.sum(np.log(R)) - 0.5 * V * LOG_2PI
    cov = np.linalg.inv(Lam)
    mean = cov @ eta
    log_z = c + 0.5 * eta @ mean + 0.5 * L * H * LOG_2PI - 0.5 * np.linalg.slogdet(Lam)[1]
    return mean.reshape(L, H), cov, log_z


def lgssm_clusters(rng: np.random.Generator, n_clusters=3, n_per=10, T=60, H=3, V=4, lengths=None):
    """Sequences from ``n_clusters`` random stable LGSSMs with distinct dynamics (rotation speeds, decay, B).

    Returns:
        (list of (T_i, V) arrays, (N,) true labels).
    """
    seqs, labels = [], []
    speeds = rng.permutation(np.linspace(0.15, 0.7, n_clusters))
    for c in range(n_clusters):
        Qm, _ = np.linalg.qr(rng.normal(size=(H, H)))
        A = Qm @ np.diag(rng.uniform(0.6, 0.95, H)) @ Qm.T
        th = speeds[c]
        A[:2, :2] = 0.95 * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        B = rng.normal(size=(V, H))
        for i in range(n_per):
            L = T if lengths is None else int(lengths[(c * n_per + i) % len(lengths)])
            h = 2.0 * rng.normal(size=H)
            X = np.empty((L, V))
            for t in range(L):
                if t:
                    h = A @ h + 0.3 * rng.normal(size=H)
                X[t] = B @ h + 0.1 * rng.normal(size=V)
            seqs.append(X)
            labels.append(c)
    return seqs, np.array(labels)


def driven_clusters(rng: np.random.Generator, n_clusters=3, n_per=10, T=60, H=3, V=4):
    """Like :func:`lgssm_clusters`, but each cluster also has a shared hidden drive mu_t (a mean trajectory)."""
    seqs, labels = [], []
    for c in range(n_clusters):
        Qm, _ = np.linalg.qr(rng.normal(size=(H, H)))
        A = Qm @ np.diag(rng.uniform(0.6, 0.9, H)) @ Qm.T
        B = rng.normal(size=(V, H))
        freq, phase = rng.uniform(0.05, 0.3), rng.uniform(0.0, 2 * np.pi)
        mu = np.outer(np.sin(freq * np.arange(T) + phase), rng.normal(size=H))
        for _ in range(n_per):
            h = 0.5 * rng.normal(size=H)
            X = np.empty((T, V))
            for t in range(T):
                if t:
                    h = A @ h + mu[t] + 0.2 * rng.normal(size=H)
                X[t] = B @ h + 0.1 * rng.normal(size=V)
            seqs.append(X)
            labels.append(c)
    return seqs, np.array(labels)
