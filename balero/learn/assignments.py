"""q(z) under the collapsed symmetric Dirichlet prior, and its concentration gamma (docs/math.md §5, §6, §7).

Notation: ``r`` is (N, K) with ``r[n, k] = q(z^n = k)``; ``g = gamma / K0`` with ``K0`` the initial number of
components (docs/math.md §8: pruning keeps ``g``); ``N_k = sum_n z^n_k`` is Poisson-binomial under q.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import digamma, gammaln, logsumexp

GAMMA_BOUNDS = (1e-4, 1e4)  # docs/math.md §6 [choice]


class AssignmentUpdate(NamedTuple):
    """Result of one sequential sweep over q(z^n).

    Attributes:
        r: (N, K) new responsibilities.
        log_prior: (N, K) the expected log-prior term <log(N_k^{-n} + g)> used for each sequence (at its turn).
    """

    r: np.ndarray
    log_prior: np.ndarray


def poisson_binomial_pmf(r: np.ndarray) -> np.ndarray:
    """Distribution of N_k = sum_n Bernoulli(r[n, k]) for every k, by the O(N^2) recursion.

    Args:
        r: (N, K) success probabilities.

    Returns:
        (K, N+1) pmf, ``pmf[k, c] = P(N_k = c)``.
    """
    N, K = r.shape
    pmf = np.zeros((K, N + 1))
    pmf[:, 0] = 1.0
    for n in range(N):
        rn = r[n][:, None]
        pmf[:, 1 : n + 2] = pmf[:, 1 : n + 2] * (1.0 - rn) + pmf[:, : n + 1] * rn
        pmf[:, 0] *= 1.0 - r[n]
    return pmf


def expected_log_dirichlet(r: np.ndarray, gamma: float, n_components_init: int) -> float:
    """Exact <log p(z | gamma)> under q(z) (docs/math.md §7), the collapsed Dirichlet term of the bound.

    Args:
        r: (N, K) responsibilities of the live components.
        gamma: concentration (> 0).
        n_components_init: K0, so that g = gamma / K0.

    Returns:
        log Gamma(gamma) - log Gamma(N + gamma) + sum_k (<log Gamma(N_k + g)> - log Gamma(g)).
    """
    N, K = r.shape
    g = gamma / n_components_init
    pmf = poisson_binomial_pmf(r)
    counts = np.arange(N + 1)
    per_k = pmf @ gammaln(counts + g) - gammaln(g)
    return float(gammaln(gamma) - gammaln(N + gamma) + np.sum(per_k))


def update_responsibilities(
    loglik: np.ndarray, r: np.ndarray, gamma: float, n_components_init: int, method: str = "exact"
) -> AssignmentUpdate:
    """One sequential sweep of coordinate updates q(z^n), n = 0..N-1 (docs/math.md §5).

    log r[n, k] = L[n, k] + <log(N_k^{-n} + g)> + const, the expectation over the other sequences' current q(z).

    Args:
        loglik: (N, K) per-sequence, per-component bounds L_nk.
        r: (N, K) current responsibilities (the sweep starts from them).
        gamma: concentration.
        n_components_init: K0.
        method: ``"exact"`` (Poisson-binomial expectation, an exact coordinate ascent) or ``"second_order"`` (the
            paper's expansion log(E + g) - Var / (2 (E + g)^2), not guaranteed to raise the bound).

    Returns:
        :class:`AssignmentUpdate`.

    Raises:
        ValueError: on an unknown ``method`` or mismatched shapes.
    """
    if loglik.shape != r.shape:
        raise ValueError(f"loglik has shape {loglik.shape}, r has {r.shape}")
    N, K = r.shape
    g = gamma / n_components_init
    r = np.array(r, dtype=float)
    log_prior = np.empty((N, K))
    if method == "exact":
        # suffix[n] = pmf of sum_{m >= n} z^m under the old r; prefix = pmf of sum_{m < n} under the new r.
        suffix = np.zeros((N + 1, K, N + 1))
        suffix[N, :, 0] = 1.0
        for n in range(N - 1, -1, -1):
            rn = r[n][:, None]
            suffix[n] = suffix[n + 1] * (1.0 - rn)
            suffix[n, :, 1:] += suffix[n + 1, :, :-1] * rn
        prefix = np.zeros((K, N + 1))
        prefix[:, 0] = 1.0
        counts = np.arange(N + 1)
        hankel = np.log(counts[:, None] + counts[None, :] + g)  # log(a + b + g)
        for n in range(N):
            # <log(N^{-n} + g)> = sum_{a, b} prefix(a) suffix(b) log(a + b + g)
            log_prior[n] = np.einsum(
                "ka,kb,ab->k", prefix[:, : n + 1], suffix[n + 1][:, : N - n], hankel[: n + 1, : N - n]
            )
            logits = loglik[n] + log_prior[n]
            r[n] = np.exp(logits - logsumexp(logits))
            rn = r[n][:, None]
            prefix[:, 1 : n + 2] = prefix[:, 1 : n + 2] * (1.0 - rn) + prefix[:, : n + 1] * rn
            prefix[:, 0] *= 1.0 - r[n]
    elif method == "second_order":
        total = r.sum(axis=0)
        var_total = np.sum(r * (1.0 - r), axis=0)
        for n in range(N):
            E = np.maximum(total - r[n], 0.0)
            var = np.maximum(var_total - r[n] * (1.0 - r[n]), 0.0)
            log_prior[n] = np.log(E + g) - var / (2.0 * (E + g) ** 2)
            logits = loglik[n] + log_prior[n]
            new = np.exp(logits - logsumexp(logits))
            total += new - r[n]
            var_total += new * (1.0 - new) - r[n] * (1.0 - r[n])
            r[n] = new
    else:
        raise ValueError(f"assignment update method must be 'exact' or 'second_order', got {method!r}")
    return AssignmentUpdate(r=r, log_prior=log_prior)


def update_concentration(
    r: np.ndarray, gamma: float, n_components_init: int, n_iter: int = 50, rtol: float = 1e-12
) -> float:
    """Minka's fixed point for gamma with exact Poisson-binomial expectations, clamped (docs/math.md §6).

    Args:
        r: (N, K) responsibilities of the live components.
        gamma: starting value.
        n_components_init: K0.
        n_iter: maximum number of fixed-point steps.
        rtol: stop when the relative change is below this.

    Returns:
        The new gamma, in ``GAMMA_BOUNDS``.
    """
    N, K = r.shape
    pmf = poisson_binomial_pmf(r)
    counts = np.arange(N + 1)
    for _ in range(n_iter):
        g = gamma / n_components_init
        num = np.sum(pmf @ digamma(counts + g) - digamma(g)) / n_components_init
        den = digamma(N + gamma) - digamma(gamma)
        new = float(np.clip(gamma * num / den, *GAMMA_BOUNDS))
        done = abs(new - gamma) <= rtol * gamma
        gamma = new
        if done:
            break
    return gamma
