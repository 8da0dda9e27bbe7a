"""Valid but awkward data fits without crashing, with a bound that never falls: sequences of very different
lengths whose late steps only a negligible responsibility reaches (docs/math.md §6, precision), sequences of 2-3
frames, and nearly singular data (constant, duplicated and collinear columns)."""

import warnings

import numpy as np
import pytest
from learn_helpers import lgssm_clusters

from balero.learn import LEARNERS, BayesianLGSSMMixture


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
    model = _fit(seqs, n_components=2, hidden_dim=2, max_iter=10, tol=0.0, init_params=labels, random_state=0,
                 **LEARNERS["paper"])  # time-indexed: on the phase grid every sequence has the same length
    _healthy(model, seqs)
    assert model.n_templates_ == 2
    assert np.abs(model.mu_).max() < 100.0  # hidden units of standardised data: O(1)


_BASE = lgssm_clusters(np.random.default_rng(11), n_clusters=2, n_per=6, T=20, H=2, V=3,
                       lengths=[20, 3, 2, 14, 2, 3])[0]
_CASES = {
    "2-3 frames each": [s[: 2 + i % 2] for i, s in enumerate(_BASE)],
    "2-3 frames among longer ones": _BASE,
    "one sequence of 2 frames": [_BASE[0][:2]],
    "a duplicated column": [np.column_stack([s, s[:, 0]]) for s in _BASE],
    "duplicated and constant columns": [np.column_stack([s, s[:, :2], np.full(len(s), -3.0)]) for s in _BASE],
    "rank-1 data": [np.outer(s[:, 0], [1.0, -2.0, 0.5]) for s in _BASE],
}


@pytest.mark.parametrize("time_base", ["phase", "time"])
@pytest.mark.parametrize("mu_mode", ["zero", "free"])
@pytest.mark.parametrize("case", list(_CASES))
def test_short_and_nearly_singular_data_fit(case, mu_mode, time_base):
    """hidden_dim above the data's rank, two restarts, long enough for ARD to switch elements off (and, from
    "zero", the free-mu_t refinement)."""
    seqs = _CASES[case]
    model = _fit(seqs, n_components=3, hidden_dim=4, max_iter=60, mu_refine_iter=20, n_init=2, mu_mode=mu_mode,
                 random_state=0, time_base=time_base)
    _healthy(model, seqs)
