"""The estimator: monotone bound, hyperparameter stationarity, explicit L_nk, sklearn contract, generation."""

import copy

import numpy as np
import pytest
from learn_helpers import lgssm_clusters
from scipy.special import digamma, logsumexp

from balero.learn import LEARNERS, BayesianLGSSMMixture
from balero.learn import engine
from balero.learn import mixture as mx
from balero.learn import parameters as par
from balero.learn.data import fit_standardisation, pack_sequences
from balero.learn.settings import fit_settings
from balero.learn.smoother import LOG_2PI, shared_covariances


@pytest.fixture(scope="module")
def small_data():
    rng = np.random.default_rng(7)
    return lgssm_clusters(rng, n_clusters=2, n_per=5, T=25, H=2, V=3, lengths=[25, 18, 25, 21, 12])


@pytest.fixture(scope="module")
def fitted(small_data):
    seqs, _ = small_data
    return BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=40, random_state=0, **LEARNERS["time"]).fit(seqs)


def _monotone(bounds, prunes, switches=()):
    prunes = set(prunes) | {s - 1 for s in switches}  # a phase switch re-evaluates F under another model
    b = np.asarray(bounds)
    bad = [
        (i + 1, b[i] - b[i + 1])
        for i in range(len(b) - 1)
        if b[i + 1] < b[i] - 1e-9 * abs(b[i + 1]) and i not in prunes
    ]
    return bad


@pytest.mark.parametrize("mu_mode", ["zero", "bayes", "free"])
def test_bound_never_decreases_in_exact_mode(small_data, mu_mode):
    """Over 100+ rounds (and 20 more with mu_t unfrozen for "zero"/"bayes"), within 1e-9 relative."""
    seqs, _ = small_data
    model = BayesianLGSSMMixture(
        n_components=4,
        hidden_dim=3,
        max_iter=110,
        mu_refine_iter=20,
        tol=0.0,
        mu_mode=mu_mode,
        learn_initial_mean_precision=True,
        random_state=1,
    )
    with pytest.warns(mx.ConvergenceWarning):
        model.fit(seqs)
    assert len(model.lower_bounds_) == 111 + (0 if mu_mode == "free" else 21)
    if mu_mode == "zero":  # unfreezing mu_t leaves the bound unchanged
        (s,) = model.phase_switches_
        assert model.lower_bounds_[s] == pytest.approx(model.lower_bounds_[s - 1], rel=1e-13)
    if mu_mode != "free":
        assert model.mu_refined_ and np.any(model.mu_ != 0.0)
    assert _monotone(model.lower_bounds_, model.prune_iterations_, model.phase_switches_) == []
    assert model.bound_decreases_ == []
    assert np.all(np.isfinite(model.lower_bounds_))


def test_warm_start_steps_never_decrease_the_bound(small_data):
    seqs, _ = small_data
    model = BayesianLGSSMMixture(
        n_components=3, hidden_dim=3, max_iter=1, mu_refine_iter=0, warm_start=True, tol=0.0, random_state=2
    )
    import warnings

    bounds = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mx.ConvergenceWarning)
        for _ in range(15):
            model.fit(seqs)
            bounds.append(model.lower_bound_)
    assert np.all(np.diff(bounds) >= -1e-9 * np.abs(bounds[1:]))
    assert len(model.lower_bounds_) >= 15


def test_a_phase_model_with_velocity_columns_warm_starts_on_its_own_grid(small_data):
    # the warm refit once put its sequences on the phase grid twice (the velocity columns scaled by T - 1 twice)
    seqs, _ = small_data
    from balero.learn import LEARNERS

    model = BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=3, mu_refine_iter=0, warm_start=True,
                                 tol=0.0, random_state=0, **{**LEARNERS["phase"], "phase_frames": 12},
                                 velocity_columns=[1])
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", mx.ConvergenceWarning)
        first = model.fit(seqs).lower_bound_
        second = model.fit(seqs).lower_bound_
    assert second >= first - 1e-9 * abs(first)


def test_second_order_mode_records_every_decrease(small_data):
    seqs, _ = small_data
    model = BayesianLGSSMMixture(
        n_components=4, hidden_dim=3, max_iter=60, tol=0.0, assignment_update="second_order", random_state=3
    )
    with pytest.warns(mx.ConvergenceWarning):
        model.fit(seqs)
    recorded = {d["iteration"] for d in model.bound_decreases_}
    assert {i for i, _ in _monotone(model.lower_bounds_, model.prune_iterations_, model.phase_switches_)} == recorded
    assert all(d["step"] in ("q(z) sweep", "q(Theta)/hyperparameter updates") for d in model.bound_decreases_)


def _state(seqs, K=3, H=3, mu_mode="bayes", n_iter=6, seed=0):
    # "bayes" exercises every term of the bound (q(mu) variances included)
    est = BayesianLGSSMMixture(n_components=K, hidden_dim=H, mu_mode=mu_mode)
    settings = fit_settings(est)
    data, _ = pack_sequences(seqs, fit_standardisation(seqs))
    state = engine.initial_restart(data, settings, K, np.random.default_rng(seed))
    res = engine.run_restart(data, settings, state, n_iter)
    return data, settings, res


def test_explicit_bound_matches_filter_form(small_data):
    """L_nk from the filter + deltas equals docs/math.md §7's explicit expectation computed from dense moments."""
    seqs, _ = small_data
    data, settings, res = _state(seqs)
    post, hyper = res.post, res.hyper
    K, H = post.m1.shape
    T, N, V = data.v.shape
    m_all = np.empty((K, T, N, H))
    L, _ = engine.e_step(data, post, hyper, 2, (0.0, 0.0), m_all)
    model = par.expected_model(post, hyper)
    shared = shared_covariances(model, data.unique_lengths, merge_tol=0.0, return_marginals=True)
    eL = lambda a, b: digamma(a) - np.log(b)  # noqa: E731  <log rho>
    for k in range(K):
        Q, R, P1 = model.Q[k], model.R[k], model.P1[k]
        A, B, m1bar, mu, s = post.A[k], post.B[k], post.m1[k], hyper.mu[k], hyper.mu_var[k]
        for n in range(N):
            Ln, g = data.lengths[n], data.group[n]
            m = m_all[k, :Ln, n]
            P = shared.cov[g, :Ln, k] + m[:, :, None] * m[:, None, :]
            Pc = shared.cross[g, :Ln, k] + m[:, :, None] * np.vstack([np.zeros((1, H)), m[:-1]])[:, None, :]
            v = data.v[:Ln, n]
            total = 0.0
            for t in range(Ln):
                total += 0.5 * np.sum(eL(post.a_V[k], post.b_V[k])) - 0.5 * V * LOG_2PI
                total -= 0.5 * np.trace(
                    np.diag(R) @ (np.outer(v[t], v[t]) - 2 * B @ np.outer(m[t], v[t]) + B @ P[t] @ B.T)
                )
                total -= 0.5 * np.trace(model.S_B[k] @ P[t])
            for t in range(1, Ln):
                d = m[t] - A @ m[t - 1]
                E = (
                    P[t]
                    - A @ Pc[t].T
                    - Pc[t] @ A.T
                    + A @ P[t - 1] @ A.T
                    - np.outer(mu[t], d)
                    - np.outer(d, mu[t])
                    + np.outer(mu[t], mu[t])
                )
                total += 0.5 * np.sum(eL(post.a_H[k], post.b_H[k])) - 0.5 * H * LOG_2PI
                total -= 0.5 * np.trace(np.diag(Q) @ E) + 0.5 * np.trace(model.S_A[k] @ P[t - 1]) + 0.5 * Q @ s[t]
            total += 0.5 * np.sum(eL(post.a_1[k], post.b_1[k])) - 0.5 * H * LOG_2PI - 0.5 * H / post.kappa[k]
            total -= 0.5 * np.trace(
                np.diag(P1) @ (P[0] - np.outer(m1bar, m[0]) - np.outer(m[0], m1bar) + np.outer(m1bar, m1bar))
            )
            total += shared.entropy[g, k]
            np.testing.assert_allclose(L[n, k], total, rtol=1e-10)


def _kl_total(post, hyper, priors):
    return np.sum(par.kl_parameters(post, hyper, priors))


@pytest.mark.parametrize("name", ["alpha", "beta", "omega", "mu_precision"])
def test_hyperparameter_updates_are_stationary_points(small_data, name):
    """With q fixed, F depends on alpha, beta, omega, lambda only through -KL: d(-KL)/d(log x) = 0 after the update."""
    seqs, _ = small_data
    data, settings, res = _state(seqs)
    post, hyper, priors = res.post, res.hyper, settings.priors
    hyper = par.update_ard(post, hyper)
    hyper = par.update_omega(post, hyper)
    # lambda: refresh q(mu) and lambda with the statistics of the final responsibilities
    m_all = np.empty((post.m1.shape[0],) + data.v.shape[:2] + (post.m1.shape[1],))
    _, sums = engine.e_step(data, post, hyper, 4, (0.0, 0.0), m_all)
    from balero.learn.statistics import sufficient_statistics

    stats = sufficient_statistics(res.r, m_all, data, sums)
    hyper = par.update_mu(stats, post, hyper, priors)
    x = getattr(hyper, name)
    capped = x >= par.ARD_CAP * (1 - 1e-12)
    rng = np.random.default_rng(0)
    for _ in range(5):
        idx = tuple(rng.integers(s) for s in x.shape)
        if capped[idx]:
            continue
        eps = 1e-5
        vals = []
        for sgn in (+1, -1):
            y = x.copy()
            y[idx] *= np.exp(sgn * eps)
            vals.append(-_kl_total(post, hyper._replace(**{name: y}), priors))
        grad = (vals[0] - vals[1]) / (2 * eps)
        assert abs(grad) < 1e-5, (name, idx, grad)


@pytest.mark.parametrize("mu_mode", ["free", "bayes"])
def test_mu_update_is_a_stationary_point(small_data, mu_mode):
    """The mu-dependent part of F, computed from the raw smoothed means, has zero gradient after update_mu."""
    seqs, _ = small_data
    data, settings, res = _state(seqs, mu_mode=mu_mode)
    post, hyper, priors, r = res.post, res.hyper, settings.priors, res.r
    K, H = post.m1.shape
    T, N, _ = data.v.shape
    m_all = np.empty((K, T, N, H))
    _, sums = engine.e_step(data, post, hyper, 4, (0.0, 0.0), m_all)
    from balero.learn.statistics import sufficient_statistics

    stats = sufficient_statistics(r, m_all, data, sums)
    # q(mu) is the maximiser for the lambda it was computed with (lambda's own step is tested above)
    hyper = par.update_mu(stats, post, hyper, priors._replace(learn_mu_precision=False))
    rho = post.a_H / post.b_H

    def f_mu(mu, var, k):
        # sum_n r sum_{t<T_n} -1/2 <rho_i> ((m_t - A m_{t-1} - mu_t)^2 + var), minus KL(q(mu) || p(mu)) if bayes
        tot = 0.0
        for n in range(N):
            Ln = data.lengths[n]
            d = m_all[k, 1:Ln, n] - m_all[k, : Ln - 1, n] @ post.A[k].T
            tot += r[n, k] * np.sum(-0.5 * rho[k] * ((d - mu[1:Ln]) ** 2 + var[1:Ln]))
        if mu_mode == "bayes":
            tot -= par.kl_mu(hyper._replace(mu=mu[None], mu_var=var[None], mu_precision=hyper.mu_precision[k : k + 1]))[
                0
            ]
        return tot

    rng = np.random.default_rng(1)
    for k in range(K):
        if r[:, k].sum() < 1e-3:
            continue
        for _ in range(3):
            t, i = rng.integers(1, data.lengths.max()), rng.integers(H)
            eps = 1e-5
            for field in ("mu",) + (("mu_var",) if mu_mode == "bayes" else ()):
                base = getattr(hyper, field)[k].copy()
                vals = []
                for sgn in (+1, -1):
                    y = base.copy()
                    y[t, i] += sgn * eps * (1 if field == "mu" else base[t, i])
                    args = (y, hyper.mu_var[k]) if field == "mu" else (hyper.mu[k], y)
                    vals.append(f_mu(*args, k))
                scale = max(1.0, abs(vals[0]))
                assert abs(vals[0] - vals[1]) / (2 * eps) < 1e-6 * scale, (field, k, t, i)


@pytest.mark.parametrize("refine", [0, 10])
def test_bound_terms_add_up_to_the_bound_and_match_a_recomputation(small_data, refine):
    seqs, _ = small_data
    model = BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=30, mu_refine_iter=refine, random_state=2,
                                 **LEARNERS["time"])
    model.fit(seqs)
    terms = model.bound_terms_
    assert len(terms["parameter_kl"]) == model.n_components_ and min(terms["parameter_kl"]) > 0
    total = terms["data_fit"] + terms["assignment_prior"] + terms["assignment_entropy"] - sum(terms["parameter_kl"])
    np.testing.assert_allclose([terms["total"], total], model.lower_bound_, rtol=1e-12)
    # Brute force from the fitted attributes: the data fit from L_nk of the training sequences, the KL per template
    # from the fitted posteriors (in the fitted templates' order).
    L = model._loglik(seqs, law="fitted")
    np.testing.assert_allclose(terms["data_fit"], np.sum(model.responsibilities_ * L), rtol=1e-9)
    priors = fit_settings(model).priors
    if refine:
        priors = priors._replace(mu_mode="free")
    np.testing.assert_allclose(terms["parameter_kl"], par.kl_parameters(model.post_, model.hyper_, priors),
                               rtol=1e-12)


def test_fit_predict_equals_fit_then_predict_and_seed_reproduces(small_data):
    seqs, _ = small_data
    kw = dict(n_components=3, hidden_dim=3, max_iter=30, random_state=11)
    a = BayesianLGSSMMixture(**kw)
    labels = a.fit_predict(seqs)
    b = BayesianLGSSMMixture(**kw).fit(seqs)
    np.testing.assert_array_equal(labels, b.predict(seqs))
    assert a.lower_bound_ == b.lower_bound_
    np.testing.assert_array_equal(a.lower_bounds_, b.lower_bounds_)


def test_permuting_sequences_leaves_the_fit_unchanged(small_data):
    seqs, _ = small_data
    kw = dict(n_components=3, hidden_dim=3, max_iter=20, random_state=5)
    a = BayesianLGSSMMixture(**kw).fit(seqs)
    perm = np.random.default_rng(0).permutation(len(seqs))
    b = BayesianLGSSMMixture(**kw).fit([seqs[i] for i in perm])
    # the same arithmetic in another order: equal up to rounding accumulated over the rounds
    np.testing.assert_allclose(b.lower_bound_, a.lower_bound_, rtol=1e-10)
    np.testing.assert_allclose(b.predict_proba(seqs), a.predict_proba(seqs), atol=1e-10)


def test_label_start_follows_the_sequences_through_packing(small_data):
    """Labels are given in the caller's order; the fit packs the sequences longest first. An arbitrary labelling,
    fitted for one round, must give the same fit whatever the order the sequences and their labels come in (it
    would not if the labels were applied in the packed order)."""
    seqs, _ = small_data
    labels = np.array([0, 1, 2, 0, 1, 2, 2, 1, 0, 0])
    kw = dict(n_components=3, hidden_dim=3, max_iter=1, mu_refine_iter=0)
    a = BayesianLGSSMMixture(init_params=labels, **kw).fit(seqs)
    perm = np.random.default_rng(1).permutation(len(seqs))
    b = BayesianLGSSMMixture(init_params=labels[perm], **kw).fit([seqs[i] for i in perm])
    scale = abs(a.lower_bounds_[0])
    np.testing.assert_allclose(b.lower_bounds_, a.lower_bounds_, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(b.predict_proba(seqs), a.predict_proba(seqs), atol=1e-10)
    shuffled = BayesianLGSSMMixture(init_params=labels[perm], **kw).fit(seqs)
    assert abs(shuffled.lower_bound_ - a.lower_bound_) > 1e-3 * scale
    assert a.restarts_[0]["init"] == "labels"


def test_true_labels_start_keeps_the_true_clusters(small_data):
    seqs, truth = small_data
    m = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=20, init_params=np.asarray(truth)).fit(seqs)
    assert m.n_templates_ == 2
    pred = m.predict(seqs)
    assert len({(t, p) for t, p in zip(truth, pred)}) == 2  # one template per true cluster


def test_probabilities_scores_and_relabelling(fitted, small_data):
    seqs, _ = small_data
    p = fitted.predict_proba(seqs)
    assert p.shape == (len(seqs), fitted.n_templates_)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    assert np.all(np.diff(fitted.weights_) <= 0)
    np.testing.assert_allclose(fitted.weights_.sum(), 1.0)
    s = fitted.score_samples(seqs)
    assert s.shape == (len(seqs),) and np.all(np.isfinite(s))
    assert fitted.score(seqs) == pytest.approx(s.mean())
    # the LGSSMs' parameters are per component; the two clusters are two templates
    K = fitted.n_components_
    assert fitted.A_.shape == (K, 3, 3) and fitted.B_.shape == (K, 3, 3)
    assert fitted.n_timesteps_.shape == (K,)
    assert len(fitted.pruned_hidden_dims_) == K
    assert fitted.spectral_radius_.shape == (K,)
    assert fitted.n_templates_ == 2 and fitted.template_of_.shape == (K,)
    # a single test sequence, shorter than the training ones, is fine
    assert fitted.predict([seqs[0][:5]]).shape == (1,)


def test_sample_shapes_units_and_noise_free_mean(fitted, small_data):
    seqs, _ = small_data
    X, y = fitted.sample(4, component=0, random_state=0)
    assert X.shape == (4, fitted.n_timesteps_[0], 3) and np.all(y == 0)
    M1, _ = fitted.sample(2, component=0, noise=False)
    M2, _ = fitted.sample(1, component=0, noise=False, random_state=9)
    np.testing.assert_array_equal(M1[0], M1[1])
    np.testing.assert_array_equal(M1[0], M2[0])
    # the noise-free mean, rebuilt by hand in standardised units and de-standardised
    h = fitted.initial_mean_[0].copy()
    manual = []
    for t in range(fitted.n_timesteps_[0]):
        if t:
            h = fitted.A_[0] @ h + fitted.mu_[0, t]
        manual.append(fitted.B_[0] @ h * fitted.scale_ + fitted.mean_)
    np.testing.assert_allclose(M1[0], np.array(manual), rtol=1e-12, atol=1e-12)
    X, y = fitted.sample(6, n_timesteps=7, random_state=1)
    assert X.shape == (6, 7, 3) and set(y) <= set(range(fitted.n_templates_))
    with pytest.raises(ValueError, match="component"):
        fitted.sample(1, component=fitted.n_components_)
    with pytest.warns(UserWarning, match="training length"):
        fitted.sample(1, component=0, n_timesteps=40)


def test_verbose_shows_a_progress_bar(small_data, capsys):
    seqs, _ = small_data
    BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=5, verbose=1, random_state=0).fit(seqs)
    err = capsys.readouterr().err
    assert "bound" in err and "templates" in err


def test_threads_do_not_change_results(small_data, monkeypatch):
    """The E-step's component batches and the statistics' components split over threads: bit-identical."""
    from balero.learn.statistics import sufficient_statistics

    seqs, _ = small_data
    data, settings, res = _state(seqs, K=5)
    post, hyper, r = res.post, res.hyper, res.r
    K, H = post.m1.shape
    T, N, _ = data.v.shape
    m1, m2 = np.empty((K, T, N, H)), np.empty((K, T, N, H))
    L1, sums1 = engine.e_step(data, post, hyper, 2, (1e-13, 1e-13), m1, workspace={})
    L2, sums2 = engine.e_step(data, post, hyper, 2, (1e-13, 1e-13), m2, workspace={}, n_threads=2)
    np.testing.assert_array_equal(L1, L2)
    np.testing.assert_array_equal(m1, m2)
    for a, b in zip(sums1, sums2):
        np.testing.assert_array_equal(a, b)
    s1 = sufficient_statistics(r, m1, data, sums1, workspace={})
    s2 = sufficient_statistics(r, m1, data, sums1, workspace={}, n_threads=2)
    for name in s1._fields:
        np.testing.assert_array_equal(getattr(s1, name), getattr(s2, name), err_msg=name)
    # and a whole fit, with the threshold lowered so that the threads are used
    monkeypatch.setattr(engine, "THREAD_MIN_WORK", 0)
    threaded = BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=5, random_state=0).fit(seqs)
    monkeypatch.setattr(engine, "FIT_THREADS", 1)
    single = BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=5, random_state=0).fit(seqs)
    assert threaded.lower_bounds_ == single.lower_bounds_


def test_sklearn_contract_comes_from_base_estimator(fitted):
    from sklearn.base import clone
    from sklearn.exceptions import NotFittedError

    fresh = clone(fitted)
    assert fresh.get_params() == fitted.get_params() and not hasattr(fresh, "post_")
    assert fresh.set_params(max_iter=7) is fresh and fresh.max_iter == 7
    with pytest.raises(ValueError, match="Invalid parameter"):
        fresh.set_params(not_a_parameter=1)
    assert repr(BayesianLGSSMMixture(hidden_dim=3, max_iter=7, n_components=3, random_state=0)) == (
        "BayesianLGSSMMixture(hidden_dim=3, max_iter=7, n_components=3, random_state=0)")  # defaults left out
    with pytest.raises(NotFittedError, match="not fitted"):
        fresh.predict([np.zeros((5, 3))])
    with pytest.raises(NotFittedError):
        fresh.A_  # noqa: B018 - a property
    assert issubclass(NotFittedError, ValueError)


def test_a_small_fit_reproduces_its_recorded_bounds(small_data):
    """Final bounds recorded before the engine left mixture.py (equal there to the last digit on this machine's
    OpenBLAS; the tolerance allows for another BLAS's rounding): a refactoring that changes the arithmetic fails."""
    seqs, _ = small_data
    # as fitted then: q(z) updated from the first round
    plain = BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=40, random_state=0, hold_assignments=0,
                                 **LEARNERS["time"]).fit(seqs)
    merged = BayesianLGSSMMixture(n_components=6, hidden_dim=3, max_iter=1, merge_moves=3, merge_iter=5,
                                  random_state=0, init_params="random", tol=0.0, concentration=50.0,
                                  learn_concentration=False, mu_refine_iter=3, hold_assignments=0,
                                  **LEARNERS["time"]).fit(seqs)
    assert len(merged.merges_) == 1
    np.testing.assert_allclose([plain.lower_bound_, merged.lower_bound_], [-62.953699314275525, -105.3839923420167],
                               rtol=1e-9)


def test_new_recordings_are_scored_under_the_predictive_law(fitted, small_data):
    """docs/math.md §16.3: with a free mu_t each component's hidden-noise variance is widened for new recordings by
    (N_k + 1) / max(N_k - 1, 1), N_k its members; nothing else changes, and the bound's own L_nk keeps post_."""
    seqs, _ = small_data
    assert fitted.mu_refined_
    pred = fitted.predictive_posterior()
    members = fitted.responsibilities_.sum(axis=0)
    np.testing.assert_allclose(pred.b_H / fitted.post_.b_H,
                               np.repeat(((members + 1) / np.maximum(members - 1, 1))[:, None], 3, axis=1), rtol=1e-12)
    for field in pred._fields:
        if field != "b_H":
            np.testing.assert_array_equal(getattr(pred, field), getattr(fitted.post_, field))
    # the widened law: by hand, through the engine, against predict_proba_components
    widened = copy.deepcopy(fitted)
    widened.post_ = pred
    lw = widened._loglik(seqs, law="fitted") + np.log(fitted.weights_)
    np.testing.assert_allclose(fitted.predict_proba_components(seqs), np.exp(lw - logsumexp(lw, axis=1, keepdims=True)),
                               atol=1e-12)
    assert not np.allclose(fitted._loglik(seqs), fitted._loglik(seqs, law="fitted"))
    # without a free mu_t (no refinement), nothing is widened
    plain = BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=10, mu_refine_iter=0, random_state=0).fit(seqs)
    assert not plain.mu_refined_ and plain.predictive_posterior() is plain.post_


def test_held_assignments_stay_at_their_start_and_the_bound_still_rises(small_data):
    """docs/math.md §9.5: for hold_assignments rounds q(z) stays where a label (or k-means) start put it, while
    q(Theta) is updated (the bound rises); a random start is never held."""
    from balero.learn.initialization import LABEL_INIT_WEIGHT

    seqs, truth = small_data
    labels = np.array([0, 1, 2] * 4)[: len(seqs)]  # deliberately not the truth, so that free q(z) moves
    kw = dict(n_components=3, hidden_dim=2, max_iter=6, tol=0.0, mu_refine_iter=0, init_params=labels,
              random_state=0)
    held = BayesianLGSSMMixture(hold_assignments=6, **kw).fit(seqs)
    start = np.full((len(seqs), 3), (1 - LABEL_INIT_WEIGHT) / 3)
    start[np.arange(len(seqs)), labels] += LABEL_INIT_WEIGHT
    assert held.n_components_ == 3  # (stored by decreasing weight: compare each row's values, sorted)
    np.testing.assert_allclose(np.sort(held.responsibilities_, axis=1), np.sort(start, axis=1), rtol=1e-12)
    assert np.all(np.diff(held.lower_bounds_) >= -1e-9 * np.abs(np.asarray(held.lower_bounds_[1:])))
    free = BayesianLGSSMMixture(hold_assignments=0, **kw).fit(seqs)
    moved = free.responsibilities_.shape != start.shape or not np.allclose(
        np.sort(free.responsibilities_, axis=1), np.sort(start, axis=1), atol=1e-3)
    assert moved
    with pytest.raises(ValueError, match="hold_assignments"):
        BayesianLGSSMMixture(hold_assignments=-1, **kw).fit(seqs)
