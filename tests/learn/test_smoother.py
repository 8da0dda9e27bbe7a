"""The augmented Kalman filter / RTS smoother against the dense joint Gaussian and the per-sequence reference."""

import numpy as np
import pytest
from learn_helpers import dense_joint, random_model

from balero.learn.smoother import (
    kalman_smoother_reference,
    shared_covariances,
    smoothed_means,
)


def _blocks(cov, H, t, s):
    return cov[t * H : (t + 1) * H, s * H : (s + 1) * H]


@pytest.mark.parametrize("merge_tol", [0.0, 1e-13])
def test_batched_smoother_matches_dense_joint_gaussian(rng, merge_tol):
    K, H, V = 2, 3, 4
    lengths = np.array([5, 3, 5, 1, 4])
    T = lengths.max()
    model = random_model(rng, K, T, H, V)
    v = rng.normal(size=(lengths.size, T, V))
    shared = shared_covariances(model, lengths, merge_tol=merge_tol, return_marginals=True)
    means = smoothed_means(model, shared, v, lengths)
    ent = shared.entropy
    for k in range(K):
        for n, L in enumerate(lengths):
            mean, cov, log_z = dense_joint(model, v[n, :L], k)
            g = int(np.searchsorted(shared.lengths, L))
            np.testing.assert_allclose(means.m[k, :L, n], mean, rtol=1e-10, atol=1e-12)
            assert np.all(means.m[k, L:, n] == 0.0)
            np.testing.assert_allclose(means.loglik[k, n], log_z, rtol=1e-11, atol=1e-10)
            dense_ent = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * cov)[1]
            np.testing.assert_allclose(ent[g, k], dense_ent, rtol=1e-11, atol=1e-10)
            for t in range(L):
                np.testing.assert_allclose(shared.cov[g, t, k], _blocks(cov, H, t, t), atol=1e-12)
                if t:
                    np.testing.assert_allclose(shared.cross[g, t, k], _blocks(cov, H, t, t - 1), atol=1e-12)
            np.testing.assert_allclose(shared.sum_cov[g, k], sum(_blocks(cov, H, t, t) for t in range(L)), atol=1e-11)
            np.testing.assert_allclose(
                shared.sum_cross[g, k],
                sum((_blocks(cov, H, t, t - 1) for t in range(1, L)), np.zeros((H, H))),
                atol=1e-11,
            )
            np.testing.assert_allclose(shared.cov_first[g, k], _blocks(cov, H, 0, 0), atol=1e-12)


def test_reference_smoother_matches_dense_joint_gaussian(rng):
    H, V, L = 3, 2, 6
    model = random_model(rng, 1, L, H, V)
    v = rng.normal(size=(L, V))
    ref = kalman_smoother_reference(model, v)
    mean, cov, log_z = dense_joint(model, v, 0)
    np.testing.assert_allclose(ref.m, mean, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ref.log_z, log_z, rtol=1e-11)
    np.testing.assert_allclose(ref.entropy, 0.5 * np.linalg.slogdet(2 * np.pi * np.e * cov)[1], rtol=1e-11)
    for t in range(L):
        np.testing.assert_allclose(ref.cov[t], _blocks(cov, H, t, t), atol=1e-12)
        if t:
            np.testing.assert_allclose(ref.cross[t], _blocks(cov, H, t, t - 1), atol=1e-12)


def test_shared_covariance_batching_equals_per_sequence_mixed_lengths(rng):
    """Long mixed-length sequences: branches merge, and everything still equals the per-sequence smoother."""
    K, H, V = 3, 4, 3
    lengths = np.array([60, 17, 60, 45, 2, 33, 59])
    T = lengths.max()
    model = random_model(rng, K, T, H, V)
    v = rng.normal(size=(lengths.size, T, V))
    shared = shared_covariances(model, lengths, merge_tol=1e-13, return_marginals=True)
    means = smoothed_means(model, shared, v, lengths)
    exact = shared_covariances(model, lengths, merge_tol=0.0)
    np.testing.assert_allclose(shared.sum_cov, exact.sum_cov, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(shared.sum_cross, exact.sum_cross, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(shared.cov_first, exact.cov_first, rtol=1e-11, atol=1e-12)
    for k in range(K):
        for n, L in enumerate(lengths):
            ref = kalman_smoother_reference(model, v[n, :L], k)
            g = int(np.searchsorted(shared.lengths, L))
            np.testing.assert_allclose(means.m[k, :L, n], ref.m, rtol=1e-9, atol=1e-10)
            np.testing.assert_allclose(means.loglik[k, n], ref.log_z, rtol=1e-11)
            np.testing.assert_allclose(shared.entropy[g, k], ref.entropy, rtol=1e-11)
            np.testing.assert_allclose(shared.cov[g, :L, k], ref.cov, rtol=1e-9, atol=1e-11)
            np.testing.assert_allclose(shared.cross[g, 1:L, k], ref.cross[1:], rtol=1e-9, atol=1e-11)


def test_sequence_order_does_not_matter(rng):
    K, H, V = 2, 3, 2
    lengths = np.array([4, 9, 9, 6])
    model = random_model(rng, K, 9, H, V)
    v = rng.normal(size=(4, 9, V))
    shared = shared_covariances(model, lengths)
    a = smoothed_means(model, shared, v, lengths)
    perm = np.array([2, 0, 3, 1])
    b = smoothed_means(model, shared, v[perm], lengths[perm])
    np.testing.assert_allclose(b.m, a.m[:, :, perm], rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(b.loglik, a.loglik[:, perm], rtol=1e-13)


def test_inconsistent_inputs_are_refused(rng):
    model = random_model(rng, 1, 5, 3, 2)
    with pytest.raises(ValueError, match="mu covers 5"):
        shared_covariances(model, np.array([6]))
    with pytest.raises(ValueError, match="model.B"):
        shared_covariances(model._replace(B=np.zeros((1, 2, 4))), np.array([5]))


@pytest.mark.parametrize("return_marginals, merge_tol", [(False, 1e-13), (True, 1e-13), (True, 0.0)])
def test_riccati_steady_state_equals_full_recursion(rng, return_marginals, merge_tol):
    """Long mixed-length sequences whose ends lie in the steady region: the same results as without it."""
    K, H, V = 2, 3, 3
    lengths = np.array([150, 120, 150, 97, 8, 149, 131, 131, 25, 21])
    T = lengths.max()
    model = random_model(rng, K, T, H, V)
    v = rng.normal(size=(lengths.size, T, V))
    fast = shared_covariances(model, lengths, merge_tol=merge_tol, return_marginals=return_marginals)
    full = shared_covariances(model, lengths, merge_tol=0.0, steady_tol=0.0, return_marginals=return_marginals)
    assert fast.t_steady < 90 and full.t_steady == T  # the steady state is really used
    assert fast.P_inv.shape[0] == fast.t_steady + 1
    for name in ("F_end", "loglik_const", "entropy", "sum_cov", "sum_cross", "cov_first") + (
        ("cov", "cross") if return_marginals else ()
    ):
        np.testing.assert_allclose(getattr(fast, name), getattr(full, name), rtol=1e-10, atol=1e-11, err_msg=name)
    a = smoothed_means(model, fast, v, lengths)
    b = smoothed_means(model, full, v, lengths)
    np.testing.assert_allclose(a.m, b.m, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(a.loglik, b.loglik, rtol=1e-11)
    for n in (0, 3, 4):
        ref = kalman_smoother_reference(model, v[n, : lengths[n]], 1)
        np.testing.assert_allclose(a.m[1, : lengths[n], n], ref.m, rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(a.loglik[1, n], ref.log_z, rtol=1e-10)


def test_dirty_out_buffer_and_workspace_do_not_leak(rng):
    """Reused buffers may hold anything: results (zero padding included) must not depend on them."""
    K, H, V = 2, 3, 2
    lengths = np.array([120, 120, 90, 7])  # sorted: the estimator's fast path writes straight into ``out``
    model = random_model(rng, K, 120, H, V)
    v = rng.normal(size=(4, 120, V))
    shared = shared_covariances(model, lengths)
    assert shared.t_steady < 90
    clean = smoothed_means(model, shared, v, lengths)
    out = np.full((K, 120, 4, H), np.nan)
    ws = {name: np.full(10**6, np.nan) for name in ("X", "eta", "Y")}
    dirty = smoothed_means(model, shared, v, lengths, out=out, workspace=ws)
    assert dirty.m is out
    np.testing.assert_array_equal(dirty.m, clean.m)
    np.testing.assert_array_equal(dirty.loglik, clean.loglik)


@pytest.mark.parametrize("steady_tol", [1e-13, 0.0])
def test_information_form_mean_pass_equals_the_filter_form(rng, steady_tol):
    """The one-GEMM-per-step mean pass against the previous filter-form kernel (mixed lengths, ends in and
    before the steady region, V > H and V < H)."""
    from filter_form_smoother import filter_form_smoothed_means

    lengths = np.array([90, 61, 90, 3, 1, 47, 89, 61])
    for K, H, V in ((3, 4, 6), (2, 5, 2)):
        model = random_model(rng, K, lengths.max(), H, V)
        v = rng.normal(size=(lengths.size, lengths.max(), V))
        shared = shared_covariances(model, lengths, steady_tol=steady_tol)
        assert (shared.t_steady < 40) == (steady_tol > 0)
        new = smoothed_means(model, shared, v, lengths)
        old = filter_form_smoothed_means(model, shared, v, lengths)
        np.testing.assert_allclose(new.m, old.m, rtol=1e-10, atol=1e-11)
        np.testing.assert_allclose(new.loglik, old.loglik, rtol=1e-11)
