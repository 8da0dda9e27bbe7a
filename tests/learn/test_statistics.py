"""The blocked-GEMM sufficient statistics against plain loops over sequences and time steps (docs/math.md §3)."""

import numpy as np
import pytest

from balero.learn import statistics
from balero.learn.statistics import CovarianceSums, make_sequence_data, sufficient_statistics


def _brute_force(r, m, data, cov):
    """docs/math.md §3 written as loops: sum_n r_nk sum_t of each expectation (means part + covariance sums)."""
    N, K = r.shape
    T, _, V = data.v.shape
    H = m.shape[-1]
    out = {name: np.zeros((K,) + shape) for name, shape in [
        ("W_B", (H, H)), ("cross", (H, H)), ("last_outer", (H, H)), ("first_outer", (H, H)),
        ("sm", (T, H)), ("sm_prev", (T, H)), ("r_t", (T,)), ("C_B", (V, H)), ("d_B", (V,)), ("s_1", (H,)),
        ("R", ()), ("n_A", ()), ("n_B", ()),
    ]}
    for k in range(K):
        for n in range(N):
            w, L, g = r[n, k], data.lengths[n], data.group[n]
            mn, vn = m[k, :L, n], data.v[:L, n]
            out["W_B"][k] += w * (mn.T @ mn + cov.sum_cov[g, k])
            out["cross"][k] += w * (mn[1:].T @ mn[:-1] + cov.sum_cross[g, k])
            out["last_outer"][k] += w * (np.outer(mn[-1], mn[-1]) + cov.cov_last[g, k])
            out["first_outer"][k] += w * (np.outer(mn[0], mn[0]) + cov.cov_first[g, k])
            out["sm"][k, :L] += w * mn
            out["sm_prev"][k, 1:L] += w * mn[:-1]
            out["r_t"][k, :L] += w
            out["C_B"][k] += w * vn.T @ mn
            out["d_B"][k] += w * np.sum(vn**2, axis=0)
            out["s_1"][k] += w * mn[0]
            out["R"][k] += w
            out["n_A"][k] += w * (L - 1)
            out["n_B"][k] += w * L
    return out


@pytest.mark.parametrize("gemm_rows, chunk_rows", [(100, 4096), (1, 4096), (3, 20), (1, 1)])
@pytest.mark.parametrize("lengths", [[9, 9, 9, 9, 9, 9, 9], [40, 40, 31, 17, 17, 2, 1]])
def test_sufficient_statistics_equal_loops(rng, monkeypatch, lengths, gemm_rows, chunk_rows):
    """Soft, hard and empty columns of r (the r_nk > 0 subsets), equal and mixed lengths; one or several time
    steps per GEMM block (one: sum_n r m_t from the row of ones) and one or several chunks."""
    monkeypatch.setattr(statistics, "GEMM_ROWS", gemm_rows)
    monkeypatch.setattr(statistics, "CHUNK_ROWS", chunk_rows)
    lengths = np.array(lengths)
    N, T, V, H, K = lengths.size, lengths.max(), 3, 4, 4
    v = rng.normal(size=(T, N, V)) * (np.arange(T)[:, None] < lengths[None, :])[:, :, None]
    data = make_sequence_data(v, lengths)
    m = rng.normal(size=(K, T, N, H)) * (np.arange(T)[:, None] < lengths[None, :])[None, :, :, None]
    r = rng.dirichlet(np.ones(K), size=N)
    r[:, 1] = 0.0
    r[[0, 3], 1] = [0.4, 0.7]  # two sequences only
    r[:, 2] = 0.0  # a dead component
    G = data.unique_lengths.size
    cov = CovarianceSums(*(rng.normal(size=(G, K, H, H)) for _ in range(4)))
    got = sufficient_statistics(r, m, data, cov, workspace={})
    want = _brute_force(r, m, data, cov)
    for name, val in want.items():
        np.testing.assert_allclose(getattr(got, name), val, rtol=1e-12, atol=1e-12, err_msg=name)
    shared = sufficient_statistics(r, m[0], data, CovarianceSums(*(x[:, :1].repeat(K, 1) for x in cov)), m_shared=True)
    want = _brute_force(r, np.repeat(m[:1], K, 0), data, CovarianceSums(*(x[:, :1].repeat(K, 1) for x in cov)))
    np.testing.assert_allclose(shared.W_B, want["W_B"], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n_heavy", [20, 300])
def test_steps_reached_only_by_negligible_weight_keep_full_precision(rng, n_heavy):
    """docs/math.md §6, precision: n_heavy sequences of weight 1 end after 6 steps, three longer ones with weights
    1e-200..1e-100 go on. sum_n r m_{t-1} over the sequences that reach t, and with it the free mu_t update (a
    weighted mean of m_t - A m_{t-1}), must keep full relative precision there. Formed as sm[t-1] minus the
    ending sequences, the sum was their rounding error: exactly 0 (mu_t off by O(1)) with 20 of them, and with
    300 (their sum rounded in another order by the GEMM) ~1e86 times too large, as on JapaneseVowels."""
    from balero.learn import parameters

    lengths = np.array([12, 10, 8] + [6] * n_heavy)
    N, T, V, H = lengths.size, lengths.max(), 3, 2
    alive = np.arange(T)[:, None] < lengths[None, :]
    data = make_sequence_data(rng.normal(size=(T, N, V)) * alive[:, :, None], lengths)
    m = rng.normal(size=(1, T, N, H)) * alive[None, :, :, None]
    r = np.ones((N, 1))
    r[:3, 0] = [1e-200, 1e-150, 1e-100]
    cov = CovarianceSums(*(np.zeros((data.unique_lengths.size, 1, H, H)) for _ in range(4)))
    stats = sufficient_statistics(r, m, data, cov, workspace={})
    want = _brute_force(r, m, data, cov)
    np.testing.assert_allclose(stats.sm_prev, want["sm_prev"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(stats.r_t, want["r_t"], rtol=1e-12, atol=0)

    priors = parameters.Priors(mu_mode="free")
    hyper = parameters.initial_hyperparameters(1, T, H, priors)
    post = parameters.update_parameters(stats, hyper, priors)
    mu = parameters.update_mu(stats, post, hyper, priors).mu[0]
    A = post.A[0]
    resid = m[0, 1:] - np.einsum("ij,tnj->tni", A, m[0, :-1])  # (T - 1, N, H): m_t - A m_{t-1}
    w = alive[1:] * r[:, 0]
    want_mu = np.einsum("tn,tnh->th", w / w.sum(axis=1, keepdims=True), resid)
    np.testing.assert_allclose(mu[1:], want_mu, rtol=1e-9, atol=1e-12)
