"""q(Theta^k), its KL to the prior, and the type-II ML hyperparameter updates (docs/math.md §3, §4, §6, §7).

Everything is vectorised over a batch of ``K`` components. Notation: ``H`` hidden, ``V`` observed, ``T`` the
longest training length; row ``i`` of A has its own G_i = W_A + diag(alpha_i); B has one G_B = W_B + diag(beta).

A departure from the paper (docs/math.md §6.1, for the docs/math.md §12 risk): besides the paper's
unpenalised type-II ML point estimates of mu_t (``mu_mode="free"``) and mu_t = 0 (``mu_mode="zero"``), the
hidden-noise means can be treated as random variables (``mu_mode="bayes"``): prior mu_{t,i} ~ N(0, 1/lambda_k),
mean-field factor q(mu_{t,i}) = N(mbar_{t,i}, s_{t,i}), lambda_k by type-II ML. Then (all exact coordinate
ascents of the bound):

- q(mu): precision 1/s_{t,i} = <rho^H_i> r_t + lambda, mean mbar_t = s_t * <rho^H> (sum r m_t - A sum r m_{t-1});
- the E-step uses mbar_t and adds -1/2 sum_{t=2}^{T_n} sum_i <rho^H_i> s_{t,i} to L_nk;
- d_A uses <mu_t^2> = mbar_t^2 + s_t; F subtracts KL(q(mu) || p(mu));
- lambda_k: maximised jointly with q(mu) (a 1-D problem, see ``_best_mu_precision``); the plain fixed point
  lambda <- (T-1) H / sum (mbar^2 + s) converged far too slowly when mu is not needed (lambda -> infinity).

Unlike the point estimate, each mu_t now costs its Occam factor, so a component does not gain by fitting the mean
trajectory of a handful of sequences (the cluster-splitting risk of docs/math.md §12). It fixed the splitting on plain
LGSSM clusters, but on Balero-like data (mean trajectories, H=35) it merged distinct styles, so the estimator's
default is ``mu_mode="zero"`` (see :class:`~balero.learn.BayesianLGSSMMixture`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import digamma, gammaln

from balero.learn.smoother import AugmentedLGSSM

ARD_CAP = 1e12  # docs/math.md §8
PRUNED_PRECISION = 1e6  # docs/math.md §8: a hidden column/element counts as pruned above this


class Priors(NamedTuple):
    """Fixed prior parameters (docs/math.md §1 defaults) and the mu_t treatment.

    Attributes:
        a_H, b_H: Gamma shape and rate of the hidden-noise precisions.
        a_V, b_V: Gamma shape and rate of the observation-noise precisions.
        a_1, b_1: Gamma shape and rate of the initial-state precisions.
        mu_mode: ``"free"``, ``"bayes"`` or ``"zero"`` (module docstring).
        learn_mu_precision: type-II ML for lambda (``mu_mode="bayes"``).
    """

    a_H: float = 1e-3
    b_H: float = 1e-3
    a_V: float = 1e-3
    b_V: float = 1e-3
    a_1: float = 1.0
    b_1: float = 1.0
    mu_mode: str = "free"
    learn_mu_precision: bool = True


class Hyperparameters(NamedTuple):
    """Type-II ML hyperparameters per component.

    Attributes:
        alpha: (K, H, H) ARD precisions of the elements of A.
        beta: (K, H) ARD precisions of the columns of B.
        omega: (K,) prior precision scale of mu_1.
        mu: (K, T, H) hidden-noise means, or the means of q(mu) (``mu[:, 0]`` unused, 0).
        mu_var: (K, T, H) variances of q(mu) (0 unless ``mu_mode="bayes"``).
        mu_precision: (K,) prior precision lambda of mu (``mu_mode="bayes"``).
    """

    alpha: np.ndarray
    beta: np.ndarray
    omega: np.ndarray
    mu: np.ndarray
    mu_var: np.ndarray
    mu_precision: np.ndarray


class SufficientStatistics(NamedTuple):
    """r-weighted statistics of q(h) per component (docs/math.md §3), kept raw so that mu can change afterwards.

    Attributes:
        R: (K,) sum_n r_nk.
        n_A: (K,) sum_n r_nk (T_n - 1).
        n_B: (K,) sum_n r_nk T_n.
        W_B: (K, H, H) sum_n r sum_t <h_t h_t'>.
        last_outer: (K, H, H) sum_n r <h_{T_n} h_{T_n}'>.
        first_outer: (K, H, H) sum_n r <h_1 h_1'>.
        cross: (K, H, H) sum_n r sum_{t>=2} <h_t h_{t-1}'>.
        sm: (K, T, H) sum_n r m_t over the sequences reaching t.
        sm_prev: (K, T, H) sum_n r m_{t-1} over the sequences reaching t (``sm_prev[:, 0] = 0``).
        r_t: (K, T) sum_n r over the sequences reaching t.
        C_B: (K, V, H) sum_n r sum_t v_t m_t'.
        d_B: (K, V) sum_n r sum_t v_t^2.
        s_1: (K, H) sum_n r m_1.
    """

    R: np.ndarray
    n_A: np.ndarray
    n_B: np.ndarray
    W_B: np.ndarray
    last_outer: np.ndarray
    first_outer: np.ndarray
    cross: np.ndarray
    sm: np.ndarray
    sm_prev: np.ndarray
    r_t: np.ndarray
    C_B: np.ndarray
    d_B: np.ndarray
    s_1: np.ndarray


class ParameterPosterior(NamedTuple):
    """q(Theta^k) for a batch of components: Normal-Gamma factors (docs/math.md §2, §3).

    Attributes:
        A: (K, H, H) posterior mean of A (rows a_i).
        A_cov: (K, H, H, H) G_i^-1 for each row i (q(a_i | rho) = N(A[i], (rho G_i)^-1)).
        A_logdet: (K, H) log|G_i|.
        a_H, b_H: (K, H) Gamma shape and rate of q(rho^H_i).
        B: (K, V, H) posterior mean of B.
        B_cov: (K, H, H) G_B^-1.
        B_logdet: (K,) log|G_B|.
        a_V, b_V: (K, V) Gamma shape and rate of q(rho^V_i).
        m1: (K, H) posterior mean of mu_1.
        kappa: (K,) omega + R, the precision scale of q(mu_1 | rho^1).
        a_1, b_1: (K, H) Gamma shape and rate of q(rho^1_i).
    """

    A: np.ndarray
    A_cov: np.ndarray
    A_logdet: np.ndarray
    a_H: np.ndarray
    b_H: np.ndarray
    B: np.ndarray
    B_cov: np.ndarray
    B_logdet: np.ndarray
    a_V: np.ndarray
    b_V: np.ndarray
    m1: np.ndarray
    kappa: np.ndarray
    a_1: np.ndarray
    b_1: np.ndarray


def take(tup, idx):
    """Select components ``idx`` (array of indices or boolean mask) of a per-component NamedTuple."""
    return type(tup)(*(np.asarray(x)[idx] for x in tup))


def concatenate(tuples):
    """Concatenate per-component NamedTuples along the component axis."""
    return type(tuples[0])(*(np.concatenate(xs, axis=0) for xs in zip(*tuples)))


def _chol_inv_logdet(X):
    L = np.linalg.cholesky(X)
    L_inv = np.linalg.inv(L)
    return np.swapaxes(L_inv, -1, -2) @ L_inv, 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)


def transition_statistics(stats: SufficientStatistics, mu: np.ndarray, mu_var: np.ndarray):
    """W_A, C_A and d_A of docs/math.md §3 for the given mu (and q(mu) variances, zero for point estimates).

    Returns:
        (W_A (K, H, H), C_A (K, H, H), d_A (K, H)).
    """
    W_A = stats.W_B - stats.last_outer
    C_A = stats.cross - np.einsum("kth,ktj->khj", mu[:, 1:], stats.sm_prev[:, 1:])
    diag_2T = np.diagonal(stats.W_B - stats.first_outer, axis1=1, axis2=2)
    d_A = (
        diag_2T
        - 2.0 * np.einsum("kth,kth->kh", mu[:, 1:], stats.sm[:, 1:])
        + np.einsum("kt,kth->kh", stats.r_t[:, 1:], mu[:, 1:] ** 2 + mu_var[:, 1:])
    )
    return W_A, C_A, d_A


def update_parameters(stats: SufficientStatistics, hyper: Hyperparameters, priors: Priors) -> ParameterPosterior:
    """Exact conjugate update of q(Theta^k) (docs/math.md §3); with ``mu_mode="bayes"`` d_A uses <mu^2>.

    Args:
        stats: r-weighted statistics.
        hyper: current hyperparameters.
        priors: fixed priors.

    Returns:
        The new :class:`ParameterPosterior`.
    """
    K, H = stats.s_1.shape
    eye = np.eye(H)
    W_A, C_A, d_A = transition_statistics(stats, hyper.mu, hyper.mu_var)
    G = W_A[:, None] + eye * hyper.alpha[:, :, None, :]  # (K, i, H, H)
    G = 0.5 * (G + np.swapaxes(G, -1, -2))
    A_cov, A_logdet = _chol_inv_logdet(G)
    A = np.einsum("kijl,kil->kij", A_cov, C_A)
    # Schur complements, >= 0 exactly; clip rounding (docs/math.md §3 safeguard)
    resid_A = np.maximum(d_A - np.einsum("kij,kij->ki", C_A, A), 0.0)
    a_H = priors.a_H + 0.5 * stats.n_A[:, None] + np.zeros((K, H))
    b_H = priors.b_H + 0.5 * resid_A

    G_B = stats.W_B + eye * hyper.beta[:, None, :]
    G_B = 0.5 * (G_B + np.swapaxes(G_B, -1, -2))
    B_cov, B_logdet = _chol_inv_logdet(G_B)
    B = stats.C_B @ B_cov
    resid_B = np.maximum(stats.d_B - np.einsum("kvh,kvh->kv", stats.C_B, B), 0.0)
    a_V = priors.a_V + 0.5 * stats.n_B[:, None] + np.zeros_like(stats.d_B)
    b_V = priors.b_V + 0.5 * resid_B

    kappa = hyper.omega + stats.R
    m1 = stats.s_1 / kappa[:, None]
    S1 = np.diagonal(stats.first_outer, axis1=1, axis2=2)
    a_1 = priors.a_1 + 0.5 * stats.R[:, None] + np.zeros((K, H))
    b_1 = priors.b_1 + 0.5 * np.maximum(S1 - stats.s_1**2 / kappa[:, None], 0.0)
    return ParameterPosterior(
        A=A,
        A_cov=A_cov,
        A_logdet=A_logdet,
        a_H=a_H,
        b_H=b_H,
        B=B,
        B_cov=B_cov,
        B_logdet=B_logdet,
        a_V=a_V,
        b_V=b_V,
        m1=m1,
        kappa=kappa,
        a_1=a_1,
        b_1=b_1,
    )


def expected_model(post: ParameterPosterior, hyper: Hyperparameters) -> AugmentedLGSSM:
    """The augmented LGSSM of docs/math.md §4 for q(Theta).

    Means of A, B and mu_1, expected precisions, S_A = sum_i G_i^-1 and S_B = V G_B^-1.
    """
    V = post.B.shape[1]
    S_A = np.sum(post.A_cov, axis=1)
    S_A = 0.5 * (S_A + np.swapaxes(S_A, -1, -2))
    return AugmentedLGSSM(
        A=post.A,
        B=post.B,
        Q=post.a_H / post.b_H,
        R=post.a_V / post.b_V,
        P1=post.a_1 / post.b_1,
        m1=post.m1,
        mu=hyper.mu,
        S_A=S_A,
        S_B=V * post.B_cov,
    )


def bound_offsets(post: ParameterPosterior) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The deltas of docs/math.md §4 (information form, no 2 pi terms): L_nk = log Z + d1 + (T_n - 1) dA + T_n dB.

    Returns:
        (delta_1, delta_A, delta_B), each (K,).
    """
    H = post.m1.shape[1]
    # <log rho> - log <rho> = psi(a) - log a for a Gamma(a, b)
    d1 = 0.5 * np.sum(digamma(post.a_1) - np.log(post.a_1), axis=1) - 0.5 * H / post.kappa
    dA = 0.5 * np.sum(digamma(post.a_H) - np.log(post.a_H), axis=1)
    dB = 0.5 * np.sum(digamma(post.a_V) - np.log(post.a_V), axis=1)
    return d1, dA, dB


def kl_gamma(a, b, a0, b0):
    """KL(Gam(a, b) || Gam(a0, b0)), shape/rate (docs/math.md §7)."""
    return (a - a0) * digamma(a) - gammaln(a) + gammaln(a0) + a0 * (np.log(b) - np.log(b0)) + a * (b0 - b) / b


def kl_parameters(post: ParameterPosterior, hyper: Hyperparameters, priors: Priors) -> np.ndarray:
    """KL(q(Theta^k) || p(Theta^k | hyper)) per component (docs/math.md §7), plus KL(q(mu) || p(mu)) if ``"bayes"``.

    Returns:
        (K,) non-negative apart from the mu-prior term.
    """
    H = post.m1.shape[1]
    rho_H = post.a_H / post.b_H
    rho_V = post.a_V / post.b_V
    rho_1 = post.a_1 / post.b_1
    alpha, beta, omega = hyper.alpha, hyper.beta, hyper.omega
    A_diag = np.diagonal(post.A_cov, axis1=-2, axis2=-1)  # (K, i, j)
    kl_A = kl_gamma(post.a_H, post.b_H, priors.a_H, priors.b_H) + 0.5 * (
        np.sum(alpha * A_diag, axis=2)
        + rho_H * np.sum(alpha * post.A**2, axis=2)
        - H
        + post.A_logdet
        - np.sum(np.log(alpha), axis=2)
    )
    B_diag = np.diagonal(post.B_cov, axis1=-2, axis2=-1)  # (K, H)
    kl_B = kl_gamma(post.a_V, post.b_V, priors.a_V, priors.b_V) + 0.5 * (
        np.sum(beta * B_diag, axis=1)[:, None]
        + rho_V * np.einsum("kh,kvh->kv", beta, post.B**2)
        - H
        + post.B_logdet[:, None]
        - np.sum(np.log(beta), axis=1)[:, None]
    )
    kl_1 = kl_gamma(post.a_1, post.b_1, priors.a_1, priors.b_1) + 0.5 * (
        (omega / post.kappa)[:, None] + rho_1 * omega[:, None] * post.m1**2 - 1.0 + np.log(post.kappa / omega)[:, None]
    )
    kl = np.sum(kl_A, axis=1) + np.sum(kl_B, axis=1) + np.sum(kl_1, axis=1)
    if priors.mu_mode == "bayes":
        kl = kl + kl_mu(hyper)
    return kl


def kl_mu(hyper: Hyperparameters) -> np.ndarray:
    """KL(q(mu_{2:T}) || N(0, I / lambda)) per component (module docstring), (K,)."""
    lam = hyper.mu_precision[:, None, None]
    m2, s = hyper.mu[:, 1:] ** 2, hyper.mu_var[:, 1:]
    return 0.5 * np.sum(lam * (m2 + s) - 1.0 - np.log(lam * s), axis=(1, 2))


def mu_variance_offsets(post: ParameterPosterior, hyper: Hyperparameters) -> np.ndarray:
    """-1/2 sum_{t'=1}^{t} sum_i <rho^H_i> s_{t',i}, the q(mu) term of L_nk for a sequence of length t+1, (K, T)."""
    rho_H = post.a_H / post.b_H
    per_t = np.einsum("kth,kh->kt", hyper.mu_var, rho_H)
    return -0.5 * np.cumsum(per_t, axis=1)


def update_ard(post: ParameterPosterior, hyper: Hyperparameters) -> Hyperparameters:
    """ARD precisions of A's elements and B's columns (docs/math.md §6), capped at ``ARD_CAP``."""
    V = post.B.shape[1]
    rho_H = post.a_H / post.b_H
    rho_V = post.a_V / post.b_V
    A_diag = np.diagonal(post.A_cov, axis1=-2, axis2=-1)
    alpha = 1.0 / (rho_H[:, :, None] * post.A**2 + A_diag)
    beta = V / (np.einsum("kv,kvh->kh", rho_V, post.B**2) + V * np.diagonal(post.B_cov, axis1=1, axis2=2))
    return hyper._replace(alpha=np.minimum(alpha, ARD_CAP), beta=np.minimum(beta, ARD_CAP))


def update_omega(post: ParameterPosterior, hyper: Hyperparameters) -> Hyperparameters:
    """omega <- H / sum_i (1/kappa + <rho^1_i> m1_i^2) (docs/math.md §6)."""
    H = post.m1.shape[1]
    rho_1 = post.a_1 / post.b_1
    omega = H / np.sum(1.0 / post.kappa[:, None] + rho_1 * post.m1**2, axis=1)
    return hyper._replace(omega=omega)


def update_mu(
    stats: SufficientStatistics, post: ParameterPosterior, hyper: Hyperparameters, priors: Priors
) -> Hyperparameters:
    """Update mu_{2:T} (docs/math.md §6; module docstring for ``"bayes"``).

    ``"free"``: mu_t <- sum r (m_t - A m_{t-1}) / sum r; where no weight reaches t mu_t is kept, F does not depend
    on it (docs/math.md §6 guard). ``"bayes"``: q(mu), then lambda. ``"zero"``: unchanged.
    """
    if priors.mu_mode == "zero":
        return hyper
    drive = stats.sm - np.einsum("kij,ktj->kti", post.A, stats.sm_prev)  # sum r (m_t - A m_{t-1})
    if priors.mu_mode == "free":
        mu = hyper.mu.copy()
        ok = stats.r_t > 0
        mu[ok] = drive[ok] / stats.r_t[ok][:, None]
        mu[:, 0] = 0.0
        return hyper._replace(mu=mu)
    rho_H = (post.a_H / post.b_H)[:, None, :]
    a = rho_H * stats.r_t[:, :, None]  # (K, T, H) data precision of mu_t
    c = rho_H * drive
    lam = hyper.mu_precision.copy()
    if priors.learn_mu_precision:
        lam = np.array([_best_mu_precision(a[k, 1:].ravel(), c[k, 1:].ravel(), lam[k]) for k in range(lam.size)])
    prec = a + lam[:, None, None]
    mu = c / prec
    var = 1.0 / prec
    mu[:, 0] = 0.0
    var[:, 0] = 0.0
    return hyper._replace(mu=mu, mu_var=var, mu_precision=lam)


def _best_mu_precision(a: np.ndarray, c: np.ndarray, lam_old: float) -> float:
    """Jointly optimal lambda for q(mu) and lambda (``mu_mode="bayes"``), a 1-D maximisation.

    With q(mu) at its optimum for lambda, the mu part of F is g(lambda) = sum 1/2 c^2 / (a + lambda)
    + 1/2 log(lambda / (a + lambda)) (a = <rho> r_t, c = <rho> sum r (m_t - A m_{t-1})). Maximising g directly
    (bounded Brent on log lambda) replaces the fixed point lambda <- n / sum <mu^2>, which crept up by a few
    per cent per iteration when mu is not needed. The old value is kept unless g improves, so F never decreases.
    """
    from scipy.optimize import minimize_scalar

    def neg_g(log_lam):
        lam = np.exp(log_lam)
        return -0.5 * np.sum(c**2 / (a + lam) + np.log(lam) - np.log(a + lam))

    lo, hi = -np.log(ARD_CAP), np.log(ARD_CAP)
    res = minimize_scalar(neg_g, bounds=(lo, hi), method="bounded", options=dict(xatol=1e-7))
    return float(np.exp(res.x)) if res.fun < neg_g(np.log(lam_old)) else float(lam_old)


def initial_hyperparameters(
    K: int, T: int, H: int, priors: Priors | None = None, mu_precision: float = 1.0
) -> Hyperparameters:
    """docs/math.md §1 starting values: alpha = beta = omega = 1, mu = 0; with ``"bayes"``, q(mu) = p(mu)."""
    var = np.zeros((K, T, H))
    if priors is not None and priors.mu_mode == "bayes":
        var[:, 1:] = 1.0 / mu_precision
    return Hyperparameters(
        alpha=np.ones((K, H, H)),
        beta=np.ones((K, H)),
        omega=np.ones(K),
        mu=np.zeros((K, T, H)),
        mu_var=var,
        mu_precision=np.full(K, float(mu_precision)),
    )


def pruned_hidden_dimensions(hyper: Hyperparameters) -> list[np.ndarray]:
    """Hidden dimensions j whose column of B and whose off-diagonal A_ij (i != j) are all pruned (docs/math.md §8)."""
    K, H = hyper.beta.shape
    out = []
    off = ~np.eye(H, dtype=bool)
    for k in range(K):
        a_pruned = np.all((hyper.alpha[k] > PRUNED_PRECISION) | ~off, axis=0)
        out.append(np.nonzero((hyper.beta[k] > PRUNED_PRECISION) & a_pruned)[0])
    return out
