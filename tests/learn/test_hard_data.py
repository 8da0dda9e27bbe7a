"""Valid but awkward data fits without crashing, with a bound that never falls: sequences of very different
lengths whose late steps only a negligible responsibility reaches (docs/math.md §6, precision)."""

import warnings

import numpy as np

from balero.learn import BayesianLGSSMMixture


def _lgssm(rng, L, theta, B):
    A = 0.9 * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    h = rng.normal(size=2)
    X = np.empty((L, B.shape[0]))
    for t in range(L):
        if t:
            h = A @ h + 0.3 * rng.normal(size=2)
        X[t] = B @ h + 0.1 * rng.normal(size=B.shape[0])
    return X


def _fit(seqs, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence warnings are not the point
        return BayesianLGSSMMixture(**kw).fit(seqs)


def _healthy(model, seqs):
    assert np.all(np.isfinite(model.lower_bounds_))
    assert model.bound_decreases_ == []
    assert np.all(np.isfinite(model.predict_proba(seqs)))
    X, _ = model.sample(2, component=0, random_state=0)
    assert np.all(np.isfinite(X))


def test_late_steps_reached_only_by_negligible_weight():
    """The JapaneseVowels crash in small: 300 sequences of 6 frames fill component 0 and end; three of 8, 10 and 12
    frames from other dynamics go on, with responsibilities 1e-50..1e-200 under component 0. mu_t past step 6 was
    then formed from the 300's rounding error (1e86 times too large here); the first rounds diverged and
    update_parameters raised LinAlgError (with this machine's OpenBLAS; the precision itself is checked,
    BLAS-independently, by test_statistics.py)."""
    rng = np.random.default_rng(0)
    B1, B2 = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    seqs = [_lgssm(rng, 6, 0.3, B1) for _ in range(300)] + [_lgssm(rng, L, 1.2, B2) for L in (8, 10, 12)]
    labels = np.array([0] * 300 + [1] * 3)
    model = _fit(seqs, n_components=2, hidden_dim=2, mu_mode="free", max_iter=10, tol=0.0, init_params=labels,
                 random_state=0)
    _healthy(model, seqs)
    assert model.n_templates_ == 2
    assert np.abs(model.mu_).max() < 100.0  # hidden units of standardised data: O(1)

