"""q(z) and gamma against brute-force enumeration over all assignments (tiny N and K)."""

import itertools

import numpy as np
import pytest
from scipy.special import gammaln

from balero.learn.assignments import (
    expected_log_dirichlet,
    poisson_binomial_pmf,
    update_concentration,
    update_responsibilities,
)


def _log_p_z(z, K, gamma, K0):
    """log p(z | gamma) of the collapsed symmetric Dirichlet (docs/math.md §1) for one assignment vector."""
    counts = np.bincount(z, minlength=K)
    g = gamma / K0
    return gammaln(gamma) - gammaln(len(z) + gamma) + np.sum(gammaln(counts + g) - gammaln(g))


def _enumerated_dirichlet(r, gamma, K0):
    N, K = r.shape
    total = 0.0
    for z in itertools.product(range(K), repeat=N):
        total += np.prod(r[np.arange(N), z]) * _log_p_z(np.array(z), K, gamma, K0)
    return total


def _bound_z(L, r, gamma, K0):
    """The z-dependent part of F: sum r L + <log p(z)> - sum r log r, by enumeration."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ent = -np.nansum(r * np.log(r))
    return np.sum(r * L) + _enumerated_dirichlet(r, gamma, K0) + ent


def test_poisson_binomial_matches_enumeration(rng):
    r = rng.dirichlet(np.ones(3), size=5)
    pmf = poisson_binomial_pmf(r)
    for k in range(3):
        brute = np.zeros(6)
        for bits in itertools.product([0, 1], repeat=5):
            p = np.prod([r[n, k] if b else 1 - r[n, k] for n, b in enumerate(bits)])
            brute[sum(bits)] += p
        np.testing.assert_allclose(pmf[k], brute, atol=1e-15)


def test_expected_log_dirichlet_matches_enumeration(rng):
    r = rng.dirichlet(np.ones(3), size=4)
    for gamma in (0.3, 1.0, 7.0):
        np.testing.assert_allclose(expected_log_dirichlet(r, gamma, 5), _enumerated_dirichlet(r, gamma, 5), rtol=1e-12)


def test_exact_sweep_is_coordinate_maximiser(rng):
    """Each r[n] chosen by the exact sweep maximises the enumerated bound given the others."""
    N, K, K0, gamma = 4, 3, 3, 1.3
    L = rng.normal(scale=2.0, size=(N, K))
    r0 = rng.dirichlet(np.ones(K), size=N)
    new = update_responsibilities(L, r0, gamma, K0, method="exact").r
    # the sweep's first row is the exact optimum given the old r of the others
    one = r0.copy()
    one[0] = new[0]
    best = _bound_z(L, one, gamma, K0)
    for _ in range(200):
        trial = one.copy()
        trial[0] = rng.dirichlet(np.ones(K))
        assert _bound_z(L, trial, gamma, K0) <= best + 1e-12
    # and the whole sweep raises the bound
    assert _bound_z(L, new, gamma, K0) >= _bound_z(L, r0, gamma, K0) - 1e-12
    np.testing.assert_allclose(new.sum(axis=1), 1.0)


def test_exact_sweep_row_equals_enumerated_expectation(rng):
    N, K, K0, gamma = 4, 3, 4, 0.7
    L = rng.normal(size=(N, K))
    r0 = rng.dirichlet(np.ones(K), size=N)
    upd = update_responsibilities(L, r0, gamma, K0, method="exact")
    # <log(N_k^{-n} + g)> for n = 2 under rows 0, 1 new and row 3 old, by enumeration
    n = 2
    rows = np.vstack([upd.r[:2], r0[3:]])
    expect = np.zeros(K)
    for z in itertools.product(range(K), repeat=N - 1):
        p = np.prod(rows[np.arange(N - 1), z])
        counts = np.bincount(np.array(z), minlength=K)
        expect += p * np.log(counts + gamma / K0)
    np.testing.assert_allclose(upd.log_prior[n], expect, rtol=1e-12)


def test_second_order_is_close_for_hard_assignments(rng):
    N, K = 30, 3
    L = rng.normal(scale=5.0, size=(N, K))
    r0 = np.full((N, K), 1e-3)
    r0[np.arange(N), rng.integers(K, size=N)] = 1.0
    r0 /= r0.sum(1, keepdims=True)
    a = update_responsibilities(L, r0, 1.0, K, method="exact").r
    b = update_responsibilities(L, r0, 1.0, K, method="second_order").r
    np.testing.assert_allclose(a, b, atol=2e-2)
    with pytest.raises(ValueError, match="'exact' or 'second_order'"):
        update_responsibilities(L, r0, 1.0, K, method="third")


def test_concentration_update_is_stationary_and_ascends(rng):
    r = rng.dirichlet(np.full(4, 0.3), size=12)
    K0 = 6
    g0 = 2.0
    g1 = update_concentration(r, g0, K0, n_iter=500)
    f = lambda gam: expected_log_dirichlet(r, gam, K0)  # noqa: E731
    assert f(g1) >= f(g0)
    h = 1e-5 * g1
    grad = (f(g1 + h) - f(g1 - h)) / (2 * h)
    assert abs(grad * g1) < 1e-6
