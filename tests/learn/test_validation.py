"""Bad input gives a ValueError naming the problem; restarts are recorded and independent of n_jobs."""

import numpy as np
import pytest
from learn_helpers import lgssm_clusters

from balero.learn import LEARNERS, BayesianLGSSMMixture


@pytest.fixture(scope="module")
def seqs():
    return lgssm_clusters(np.random.default_rng(5), n_clusters=2, n_per=4, T=15, H=2, V=3)[0]


def _fit(data, **kw):
    kw = dict(n_components=2, hidden_dim=2, max_iter=3) | kw
    return BayesianLGSSMMixture(**kw).fit(data)


@pytest.mark.parametrize(
    "bad, match",
    [
        ([], "empty"),
        (np.zeros((4, 5)), "2-D array"),
        ("abc", "list"),
        ([np.zeros(5)], "sequence 0 has 1 dimension"),
    ],
)
def test_bad_containers(bad, match):
    with pytest.raises(ValueError, match=match):
        _fit(bad)


def test_bad_sequences_are_named(seqs):
    s = [x.copy() for x in seqs]
    s[3][4, 1] = np.nan
    with pytest.raises(ValueError, match=r"sequence 3 contains NaN or inf \(first at time step 4, column 1\)"):
        _fit(s)
    s = [x.copy() for x in seqs]
    s[2][0, 0] = np.inf
    with pytest.raises(ValueError, match="sequence 2 contains NaN or inf"):
        _fit(s)
    s = list(seqs) + [np.zeros((10, 4))]
    with pytest.raises(ValueError, match="sequence 8 has 4 columns, expected 3"):
        _fit(s)
    s = list(seqs) + [np.zeros((1, 3))]
    with pytest.raises(ValueError, match="sequence 8 has 1 time step"):
        _fit(s)
    s = list(seqs) + [[["a", "b", "c"]] * 3]
    with pytest.raises(ValueError, match="sequence 8 cannot be converted"):
        _fit(s)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(n_components=0), "n_components must be an integer >= 1"),
        (dict(n_components=[]), "n_components is an empty sequence"),
        (dict(n_components=[2, -1]), "n_components must be an integer >= 1, got -1"),
        (dict(hidden_dim=0), "hidden_dim must be an integer >= 1, got 0"),
        (dict(max_iter=0), "max_iter"),
        (dict(n_init=0), "n_init"),
        (dict(tol=-1.0), "tol"),
        (dict(init_params="pca"), "init_params"),
        (dict(init_params=[0, 1, 0]), "init_params has 3 labels, expected 8"),
        (dict(init_params=[0, 1, 2, 0, 1, 2, 0, 1]), "labels go up to 2, but n_components=2"),
        (dict(init_params=np.zeros(8)), "dtype float64"),
        (dict(init_params=[-1, 0, 0, 0, 1, 1, 1, 1]), "labels must be integers >= 0"),
        (dict(init_params=np.zeros((8, 2), int)), "1-D array of integer labels"),
        (dict(assignment_update="fast"), "assignment_update"),
        (dict(mu_mode="ridge"), "mu_mode"),
        (dict(hidden_noise_prior=(0.0, 1.0)), "hidden_noise_prior"),
        (dict(random_state=-3), "random_state"),
        (dict(n_jobs=0), "n_jobs"),
        (dict(component_batch_size=0), "component_batch_size"),
    ],
)
def test_bad_parameters(seqs, kw, match):
    with pytest.raises(ValueError, match=match):
        _fit(seqs, **kw)


def test_more_components_than_sequences_is_clipped(seqs):
    with pytest.warns(UserWarning, match="exceeds the number of sequences"):
        m = _fit(seqs[:3], n_components=7)
    assert m.restarts_[0]["n_components"] == 3
    assert m.n_templates_ <= 3


def test_constant_dimension_gives_no_nan(seqs):
    s = [np.column_stack([x, np.full(len(x), 4.2)]) for x in seqs]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = _fit(s, max_iter=10)
    assert np.all(np.isfinite(m.lower_bounds_))
    assert np.all(np.isfinite(m.predict_proba(s)))
    X, _ = m.sample(2, component=0, random_state=0)
    assert np.all(np.isfinite(X))
    np.testing.assert_allclose(X[..., -1], 4.2, atol=0.05)  # only the tiny noise allowed by the b_V prior
    M, _ = m.sample(1, component=0, noise=False)
    np.testing.assert_allclose(M[..., -1], 4.2, rtol=1e-12)


def test_predict_validates_against_the_fit(seqs):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = _fit(seqs)
    with pytest.raises(ValueError, match="sequence 0 has 2 columns, expected 3"):
        m.predict([np.zeros((5, 2))])
    with pytest.raises(ValueError, match="not fitted"):
        BayesianLGSSMMixture().predict(seqs)


def test_restarts_are_recorded_and_independent_of_n_jobs(seqs):
    import warnings

    kw = dict(n_components=[2, 3], n_init=2, max_iter=8, random_state=123)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = _fit(seqs, **kw)
        b = _fit(seqs, **kw, n_jobs=2)
    assert [r["n_components"] for r in a.restarts_] == [2, 2, 3, 3]
    assert [r["init"] for r in a.restarts_] == ["kmeans", "random", "kmeans", "random"]
    assert set(a.restarts_[0]) == {
        "n_components", "init", "seed", "lower_bound", "selection_bound", "n_templates", "n_iter", "converged",
        "merges", "merge_trials", "seconds", "refined",
    }
    assert all(r["seconds"] > 0 for r in a.restarts_ + b.restarts_)
    assert len({r["seed"] for r in a.restarts_}) == 4
    best = max(a.restarts_, key=lambda r: r["selection_bound"])
    assert a.lower_bound_ == best["lower_bound"] and a.selection_bound_ == best["selection_bound"]
    # same seeds, same restarts (bounds to rounding: worker processes may run BLAS with another thread count)
    for ra, rb in zip(a.restarts_, b.restarts_, strict=True):
        assert {k: v for k, v in ra.items() if k not in ("lower_bound", "seconds")} == {
            k: v for k, v in rb.items() if k not in ("lower_bound", "seconds")
        }
        assert ra["lower_bound"] == pytest.approx(rb["lower_bound"], rel=1e-10)
    np.testing.assert_allclose(a.predict_proba(seqs), b.predict_proba(seqs), atol=1e-8)
    # a Generator random_state works too, and the same int seed reproduces
    c = _fit(seqs, **(kw | dict(random_state=np.random.default_rng(0))))
    assert len(c.restarts_) == 4


def test_only_the_kept_restart_is_refined_and_it_equals_refining_all(seqs):
    import warnings

    kw = dict(n_components=[2, 3], n_init=2, max_iter=6, mu_refine_iter=4, random_state=7, **LEARNERS["time"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kept = _fit(seqs, **kw)
        every = _fit(seqs, **kw, refine_restarts="all")
        parallel = _fit(seqs, **kw, n_jobs=2)
    best = int(np.argmax([r["selection_bound"] for r in kept.restarts_]))
    assert [r["refined"] for r in kept.restarts_] == [i == best for i in range(4)]
    assert all(r["refined"] for r in every.restarts_)
    for i, (a, b) in enumerate(zip(kept.restarts_, every.restarts_, strict=True)):
        assert a["selection_bound"] == pytest.approx(b["selection_bound"], rel=1e-12)
        if i != best:  # not refined: its final bound is its selection bound
            assert a["lower_bound"] == a["selection_bound"] and a["n_iter"] < b["n_iter"]
    # the kept model is the one refining all restarts gives, with the same history, to rounding
    for model in (every, parallel):
        assert kept.phase_switches_ == model.phase_switches_ and kept.n_iter_ == model.n_iter_
        assert kept.prune_iterations_ == model.prune_iterations_ and kept.converged_ == model.converged_
        np.testing.assert_allclose(kept.lower_bounds_, model.lower_bounds_, rtol=1e-10)
        np.testing.assert_allclose(kept.responsibilities_, model.responsibilities_, atol=1e-8)
        np.testing.assert_allclose(kept.mu_, model.mu_, rtol=1e-6, atol=1e-9)
    assert kept.phase_switches_ and kept.selection_bound_ == kept.lower_bounds_[kept.phase_switches_[0] - 1]
    with pytest.raises(ValueError, match="refine_restarts must be one of 'kept', 'all', got 'best'"):
        _fit(seqs, refine_restarts="best")
