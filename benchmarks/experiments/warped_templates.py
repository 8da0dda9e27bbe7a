"""An experiment: a warped shape-template mixture, and where its bound puts the shipped styles.

Not part of balero: a candidate model beyond the paper for the automatic choice of templates, kept with the script
that measured it (docs/bound-analysis.md §7). Run::

    python benchmarks/experiments/warped_templates.py --check          # the likelihood against brute force
    python benchmarks/experiments/warped_templates.py --lam 0.01 1 100  # bound of the styles vs k-means partitions

The model.

Notation: sequence n has standardised frames ``v^n_t`` (t = 0..T_n-1, D columns). A
template k is a mean movement on its own time axis u, ``mu_k(u) = Phi(u) W_k`` with cubic B-splines Phi (M
functions) and coefficients ``W_k`` (M, D). Sequence n reads the template through a time warp g = (rate rho,
shift tau) from a fixed grid, ``u = rho * t + tau``, so that onset and tempo differences between members do not blur
the template. Each member deviates from the mean by its own smooth ``c^n = Phi c`` with ``c ~ N(0, s_d^2 I)`` (a
deviation every template shares the law of) plus white noise ``sigma_d^2``:

    v^n_{:,d} | z^n = k, g^n = g  ~  N(Phi_ng W_{k,:,d}, sigma_d^2 (I + Phi_ng Phi_ng^T / lam)),   lam = sigma_d^2/s_d^2

The variational posterior is q(pi) q(W) q(z, g): q(z^n, g^n) is a joint discrete distribution over templates and
warps (the warp marginalised like the template index), q(W_{k,:,d}) Gaussian. sigma_d^2 and lam are type-II ML
point estimates. Everything a sequence contributes goes through its per-warp projections onto the basis, computed
once: ``S_ng = Phi_ng^T Phi_ng`` (M, M) in its eigenbasis ``U e U^T`` and ``U^T Phi_ng^T v^n`` (M, D), so that the
cost of an iteration does not grow with the sequences' lengths.

Shapes: N sequences, G warps, K components, M basis functions, D columns; ``r`` (N, K, G).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.interpolate import BSpline
from scipy.special import digamma, gammaln, logsumexp

LOG_2PI = float(np.log(2.0 * np.pi))


class WarpGrid(NamedTuple):
    """The time warps a sequence may take, u = rate * t + shift (t and u in frames).

    Attributes:
        rates: (G,) tempo factors (> 0).
        shifts: (G,) offsets in template frames.
        log_prior: (G,) log p(g), normalised.
    """

    rates: np.ndarray
    shifts: np.ndarray
    log_prior: np.ndarray


class Basis(NamedTuple):
    """Cubic B-splines on the template axis.

    Attributes:
        knots: (M + 4,) clamped knot vector (frames).
        n_basis: M.
    """

    knots: np.ndarray
    n_basis: int


class Projections(NamedTuple):
    """Each sequence's data projected onto the basis under each warp.

    Attributes:
        evals: (N, G, M) eigenvalues e of S_ng = Phi_ng^T Phi_ng (>= 0).
        evecs: (N, G, M, M) eigenvectors U (columns).
        proj: (N, G, M, D) U^T Phi_ng^T v^n.
        sq: (N, D) sum_t (v^n_td)^2.
        lengths: (N,) T_n.
    """

    evals: np.ndarray
    evecs: np.ndarray
    proj: np.ndarray
    sq: np.ndarray
    lengths: np.ndarray


class Posterior(NamedTuple):
    """q(W) and q(pi), with the point-estimated noise.

    Attributes:
        mean: (K, D, M) E[W_{k,:,d}].
        cov: (K, D, M, M) Cov[W_{k,:,d}].
        alpha: (K,) Dirichlet parameters of q(pi).
        noise_var: (D,) sigma_d^2.
        lam: sigma_d^2 / s_d^2 (> 0).
    """

    mean: np.ndarray
    cov: np.ndarray
    alpha: np.ndarray
    noise_var: np.ndarray
    lam: float


class Priors(NamedTuple):
    """Prior settings .

    Attributes:
        coef_precision: precision of each mean coefficient, W ~ N(0, I / coef_precision) (standardised units).
        concentration: alpha_0 of the symmetric Dirichlet prior on pi (per component).
    """

    coef_precision: float
    concentration: float


def make_basis(u_min: float, u_max: float, knot_spacing: float) -> Basis:
    """Clamped cubic B-splines covering [u_min, u_max] with interior knots every ``knot_spacing`` frames."""
    n_intervals = max(1, int(np.ceil((u_max - u_min) / knot_spacing)))
    inner = np.linspace(u_min, u_min + n_intervals * knot_spacing, n_intervals + 1)
    knots = np.concatenate([[inner[0]] * 3, inner, [inner[-1]] * 3])
    return Basis(knots=knots, n_basis=len(knots) - 4)


def design_matrix(basis: Basis, u: np.ndarray) -> np.ndarray:
    """Phi (len(u), M): the basis at template times ``u``, clamped to the basis' span (the template holds its
    first and last posture beyond it)."""
    lo, hi = basis.knots[0], basis.knots[-1]
    u = np.clip(np.asarray(u, dtype=float), lo, hi - 1e-9 * max(1.0, abs(hi)))
    return BSpline.design_matrix(u, basis.knots, 3).toarray()


def make_grid(rates, shifts, rate_scale: float | None = None, shift_scale: float | None = None) -> WarpGrid:
    """The product grid of ``rates`` x ``shifts``; a Gaussian prior in log-rate and shift when scales are given,
    uniform otherwise."""
    R, S = np.meshgrid(np.asarray(rates, float), np.asarray(shifts, float), indexing="ij")
    R, S = R.ravel(), S.ravel()
    logp = np.zeros(R.size)
    if rate_scale:
        logp = logp - 0.5 * (np.log(R) / rate_scale) ** 2
    if shift_scale:
        logp = logp - 0.5 * (S / shift_scale) ** 2
    return WarpGrid(rates=R, shifts=S, log_prior=logp - logsumexp(logp))


def project(sequences: list[np.ndarray], basis: Basis, grid: WarpGrid) -> Projections:
    """The per-(sequence, warp) sufficient statistics .

    Args:
        sequences: N standardised (T_n, D) arrays.
        basis: the template basis.
        grid: the warps.
    """
    N, G, M, D = len(sequences), grid.rates.size, basis.n_basis, sequences[0].shape[1]
    evals = np.empty((N, G, M))
    evecs = np.empty((N, G, M, M))
    proj = np.empty((N, G, M, D))
    for n, v in enumerate(sequences):
        t = np.arange(len(v), dtype=float)
        Phi = np.stack([design_matrix(basis, rho * t + tau) for rho, tau in zip(grid.rates, grid.shifts)])
        S = np.einsum("gtm,gtl->gml", Phi, Phi)                     # (G, M, M)
        e, U = np.linalg.eigh(S)
        evals[n] = np.maximum(e, 0.0)
        evecs[n] = U
        proj[n] = np.einsum("gml,gtm,td->gld", U, Phi, v)           # U^T Phi^T v
    sq = np.array([np.sum(v ** 2, axis=0) for v in sequences])
    lengths = np.array([len(v) for v in sequences], dtype=float)
    return Projections(evals, evecs, proj, sq, lengths)


class _LamTerms(NamedTuple):
    """The lam-dependent, sigma-free pieces of every expected log-likelihood."""

    P: np.ndarray        # (N, G, M, M)  lam S (S + lam I)^-1 = Phi^T (I + Phi Phi^T/lam)^-1 Phi
    b: np.ndarray        # (N, G, M, D)  lam (S + lam I)^-1 Phi^T v   (original basis)
    c: np.ndarray        # (N, G, D)     v^T v - (Phi^T v)^T (S + lam I)^-1 Phi^T v
    logdet: np.ndarray   # (N, G)        log det(I + S / lam)


def lam_terms(pr: Projections, lam: float) -> _LamTerms:
    e, U, B = pr.evals, pr.evecs, pr.proj
    inv = 1.0 / (e + lam)                                            # (N, G, M)
    P = (U * (lam * e * inv)[..., None, :]) @ np.swapaxes(U, -1, -2)
    b = U @ ((lam * inv)[..., None] * B)
    c = pr.sq[:, None, :] - np.einsum("ngl,ngld->ngd", inv, B ** 2)
    logdet = np.sum(np.log1p(e / lam), axis=2)
    return _LamTerms(P, b, np.maximum(c, 0.0), logdet)


def expected_loglik(pr: Projections, terms: _LamTerms, post: Posterior, chunk: int = 16) -> np.ndarray:
    """E_q(W)[log p(v^n | z^n=k, g^n=g, W)] for every (n, k, g): (N, K, G).

    The quadratic form m^T P m + tr(P Cov) is formed per chunk of sequences, so that memory stays at
    chunk x G x K x D x M rather than N x ...
    """
    N, G, M, D = terms.b.shape
    m, cov = post.mean, post.cov                                     # (K, D, M), (K, D, M, M)
    K = m.shape[0]
    m_flat = m.reshape(K * D, M).T                                   # (M, KD)
    cov_flat = cov.reshape(K * D, M * M).T                           # (MM, KD)
    const = pr.lengths * np.sum(LOG_2PI + np.log(post.noise_var))   # (N,)
    out = np.empty((N, K, G))
    for lo in range(0, N, chunk):
        sl = slice(lo, min(N, lo + chunk))
        P = terms.P[sl].reshape(-1, M, M)                           # (x, M, M)
        Pm = P @ m_flat                                              # (x, M, KD)
        quad = np.einsum("xmj,mj->xj", Pm, m_flat) + P.reshape(-1, M * M) @ cov_flat   # (x, KD)
        lin = np.einsum("xmd,kdm->dxk", terms.b[sl].reshape(-1, M, D), m)               # (D, x, K)
        resid = terms.c[sl].reshape(-1, D).T[:, :, None] - 2.0 * lin \
            + quad.reshape(-1, K, D).transpose(2, 0, 1)                                  # (D, x, K)
        ll = -0.5 * np.tensordot(1.0 / post.noise_var, resid, axes=1)                    # (x, K)
        ll = ll.reshape(-1, G, K) - 0.5 * (const[sl, None, None] + D * terms.logdet[sl][:, :, None])
        out[sl] = ll.transpose(0, 2, 1)
    return out


def e_step(pr, terms, post, grid) -> tuple[np.ndarray, np.ndarray]:
    """q(z, g) (N, K, G) and the expected log-likelihoods it was computed from."""
    ll = expected_loglik(pr, terms, post)
    elog_pi = digamma(post.alpha) - digamma(post.alpha.sum())
    logits = ll + elog_pi[None, :, None] + grid.log_prior[None, None, :]
    N = logits.shape[0]
    log_r = logits - logsumexp(logits.reshape(N, -1), axis=1)[:, None, None]
    return np.exp(log_r), ll


def update_means(pr, terms, r, noise_var, priors: Priors) -> tuple[np.ndarray, np.ndarray]:
    """q(W_{k,:,d}) = N(mean, cov) given q(z, g)."""
    N, G, M, D = terms.b.shape
    K = r.shape[1]
    R = r.transpose(1, 0, 2).reshape(K, N * G)                      # (K, NG)
    Q = (R @ terms.P.reshape(N * G, M * M)).reshape(K, M, M)
    h = (R @ terms.b.reshape(N * G, M * D)).reshape(K, M, D)
    prec = priors.coef_precision * np.eye(M)[None, None] + Q[:, None] / noise_var[None, :, None, None]
    L = np.linalg.cholesky(prec)                                     # (K, D, M, M)
    eye = np.broadcast_to(np.eye(M), prec.shape)
    Linv = np.linalg.solve(L, eye)
    cov = np.einsum("kdji,kdjl->kdil", Linv, Linv)
    rhs = h.transpose(0, 2, 1) / noise_var[None, :, None]             # (K, D, M)
    mean = np.einsum("kdml,kdl->kdm", cov, rhs)
    return mean, cov


def weighted_resid(pr, terms, r, post) -> np.ndarray:
    """sum_nkg r_nkg * (sigma-free expected squared residual) per column d: (D,)."""
    N, G, M, D = terms.b.shape
    K = r.shape[1]
    R = r.transpose(1, 0, 2).reshape(K, N * G)
    Q = (R @ terms.P.reshape(N * G, M * M)).reshape(K, M, M)
    h = (R @ terms.b.reshape(N * G, M * D)).reshape(K, M, D)
    m, cov = post.mean, post.cov
    quad = np.einsum("kdm,kml,kdl->d", m, Q, m) + np.einsum("kml,kdml->d", Q, cov)
    lin = np.einsum("kmd,kdm->d", h, m)
    c = np.einsum("ng,ngd->d", r.sum(axis=1), terms.c)
    return c - 2.0 * lin + quad


def kl_means(post: Posterior, priors: Priors) -> float:
    """sum_kd KL(q(W_kd) || N(0, I / coef_precision))."""
    beta = priors.coef_precision
    M = post.mean.shape[-1]
    L = np.linalg.cholesky(post.cov)
    logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)
    tr = beta * np.trace(post.cov, axis1=-2, axis2=-1)
    return float(0.5 * np.sum(tr + beta * np.sum(post.mean ** 2, -1) - M - M * np.log(beta) - logdet))


def kl_dirichlet(alpha: np.ndarray, alpha0: float) -> float:
    K = alpha.size
    a0 = np.full(K, alpha0)
    s = alpha.sum()
    return float(gammaln(s) - gammaln(alpha).sum() - gammaln(a0.sum()) + gammaln(a0).sum()
                 + np.sum((alpha - a0) * (digamma(alpha) - digamma(s))))


def bound(r, ll, post, grid, priors) -> float:
    """The variational lower bound F."""
    elog_pi = digamma(post.alpha) - digamma(post.alpha.sum())
    logp = ll + elog_pi[None, :, None] + grid.log_prior[None, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        ent = -np.sum(np.where(r > 0, r * np.log(r), 0.0))
    return float(np.sum(r * logp) + ent - kl_means(post, priors) - kl_dirichlet(post.alpha, priors.concentration))


# -- the measurement ---------------------------------------------------------------------------------------------


def _fit_from(labels, pr, grid, lam, n_iter=40, tol=1e-6):
    """Coordinate ascent from a hard partition (each sequence at the identity warp) at a fixed lam.

    Returns:
        (bound, the final partition (N,)).
    """
    N, G = pr.evals.shape[:2]
    K = int(labels.max()) + 1
    g0 = int(np.argmin(np.abs(grid.rates - 1.0) + np.abs(grid.shifts)))
    r = np.full((N, K, G), 1e-6)
    r[np.arange(N), labels, g0] = 1.0
    r /= r.sum(axis=(1, 2), keepdims=True)
    priors = Priors(coef_precision=1.0, concentration=1.0)
    noise_var = np.full(pr.proj.shape[-1], 0.1)
    terms = lam_terms(pr, lam)
    previous = -np.inf
    for _ in range(n_iter):
        mean, cov = update_means(pr, terms, r, noise_var, priors)
        post = Posterior(mean, cov, priors.concentration + r.sum(axis=(0, 2)), noise_var, lam)
        noise_var = weighted_resid(pr, terms, r, post) / pr.lengths.sum()
        post = post._replace(noise_var=noise_var)
        r, ll = e_step(pr, terms, post, grid)
        F = bound(r, ll, post, grid, priors)
        if abs(F - previous) < tol * abs(F):
            break
        previous = F
    return F, r.sum(axis=2).argmax(axis=1)


def _check():
    """The expected log-likelihood against the dense Gaussian on tiny sizes."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(0)
    D, K = 2, 3
    seqs = [rng.standard_normal((T, D)) for T in (9, 12)]
    grid = make_grid([0.9, 1.1], [-1.0, 1.0])
    basis = make_basis(-1.0, 14.0, 4.0)
    M = basis.n_basis
    pr = project(seqs, basis, grid)
    lam = 0.7
    A = rng.standard_normal((K, D, M, M))
    post = Posterior(rng.standard_normal((K, D, M)), A @ np.swapaxes(A, -1, -2) / M + 0.1 * np.eye(M),
                     np.ones(K), np.array([0.3, 0.5]), lam)
    ll = expected_loglik(pr, lam_terms(pr, lam), post)
    dense = np.zeros_like(ll)
    for n, v in enumerate(seqs):
        for g in range(grid.rates.size):
            Phi = design_matrix(basis, grid.rates[g] * np.arange(len(v)) + grid.shifts[g])
            for k in range(K):
                for d in range(D):
                    C = post.noise_var[d] * (np.eye(len(v)) + Phi @ Phi.T / lam)
                    dense[n, k, g] += (multivariate_normal(Phi @ post.mean[k, d], C).logpdf(v[:, d])
                                       - 0.5 * np.trace(np.linalg.solve(C, Phi @ post.cov[k, d] @ Phi.T)))
    err = float(np.abs(ll - dense).max())
    print(f"expected log-likelihood vs dense Gaussian: max abs error {err:.2e} (values up to {np.abs(dense).max():.1f})")
    assert err < 1e-8


def main(argv=None):
    import argparse
    import time

    from sklearn.cluster import KMeans
    from sklearn.metrics import adjusted_rand_score

    parser = argparse.ArgumentParser(description="bound of the shipped styles against k-means partitions")
    parser.add_argument("--check", action="store_true", help="only check the likelihood against brute force")
    parser.add_argument("--lam", type=float, nargs="+", default=[0.01, 1.0, 100.0],
                        help="deviation ratios sigma^2 / s^2 to measure at (type-II ML gives about 0.01)")
    args = parser.parse_args(argv)
    if args.check:
        _check()
        return
    from balero import demos

    data = demos.load_default()
    labels = np.asarray(data.labels)
    stacked = np.concatenate(data.sequences)
    mean, scale = stacked.mean(0), stacked.std(0)
    seqs = [(s - mean) / scale for s in data.sequences]
    T_max = max(len(s) for s in seqs)
    rates, shifts = np.array([0.9, 0.933, 0.967, 1.0, 1.033, 1.067, 1.1]), np.arange(-24.0, 25.0, 6.0)
    grid = make_grid(rates, shifts)
    basis = make_basis(shifts.min(), rates.max() * (T_max - 1) + shifts.max(), 12.0)
    t0 = time.perf_counter()
    pr = project(seqs, basis, grid)
    print(f"{len(seqs)} sequences, {grid.rates.size} warps, {basis.n_basis} basis functions; "
          f"projections {time.perf_counter() - t0:.0f} s")

    def features(s, n=50):
        u = np.linspace(0, len(s) - 1, n)
        return np.stack([np.interp(u, np.arange(len(s)), s[:, j]) for j in range(s.shape[1])], 1).ravel()

    F = np.stack([features(s) for s in seqs])
    starts = {"styles (labels)": labels,
              "k-means, 9": KMeans(9, n_init=4, random_state=0).fit_predict(F),
              "k-means, 20": KMeans(20, n_init=4, random_state=0).fit_predict(F),
              "styles merged to 5": labels % 5}
    print(f"{'lam':>8s} {'start':20s} {'bound':>12s} {'templates':>9s} {'ARI':>6s}")
    for lam in args.lam:
        for name, start in starts.items():
            F_end, final = _fit_from(start, pr, grid, lam)
            print(f"{lam:8.3g} {name:20s} {F_end:12.1f} {len(np.unique(final)):9d} "
                  f"{adjusted_rand_score(labels, final):6.3f}", flush=True)


if __name__ == "__main__":
    main()
