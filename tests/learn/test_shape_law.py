"""The templates' shape laws (docs/math.md §18) against the dense Gaussian they stand for, and the stream against
the batch."""

import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from balero.learn import BayesianLGSSMMixture
from balero.learn import shape_law as sl


def small_law(seed=0, n_durations=None):
    rng = np.random.default_rng(seed)
    N, V, B = 9, 2, 4
    data = sl.ShapeData(weights=rng.standard_normal((N, V, B)), log_durations=np.log(rng.integers(8, 14, N)),
                        mean=np.zeros(V), scale=np.ones(V), rho=np.array([0.6, -0.3]), var=np.array([0.2, 0.5]))
    law = sl.shape_law(data, np.array([0, 0, 0, 1, 1, 1, 2, 2, 2]), 3, random_state=0)
    if n_durations is not None:
        T = np.array(n_durations, dtype=float)
        law = law._replace(durations=T, log_duration_prior=np.log(np.full((3, T.size), 1.0 / T.size)))
    return law, rng


def dense(law, T, t_all):
    """(mean (K, V*t), cov (V*t, V*t)) of the frames 0..t_all-1 of a T-frame movement, vec dimension-major."""
    K, V, B = law.means.shape
    P = sl.basis(B, T, np.arange(t_all))  # (t, B)
    A = np.kron(np.eye(V), P)  # (V t, V B)
    U = law.U.reshape(V * B, -1)
    Sigma = U @ U.T + np.diag(law.psi.ravel())
    lags = np.abs(np.subtract.outer(np.arange(t_all), np.arange(t_all)))
    noise = np.zeros((V * t_all, V * t_all))
    for v in range(V):
        noise[v * t_all:(v + 1) * t_all, v * t_all:(v + 1) * t_all] = law.var[v] * law.rho[v] ** lags
    return law.means.reshape(K, -1) @ A.T, A @ Sigma @ A.T + noise, A, Sigma


def test_the_sigma_inverse_factor_is_the_woodbury_identity():
    law, _ = small_law()
    V, B, q = law.C.shape
    U = law.U.reshape(V * B, q)
    Sigma = U @ U.T + np.diag(law.psi.ravel())
    C = law.C.reshape(V * B, q)
    np.testing.assert_allclose((np.diag(1 / law.psi.ravel()) - C @ C.T) @ Sigma, np.eye(V * B), atol=1e-7)
    assert np.isclose(law.logdet_sigma, np.linalg.slogdet(Sigma)[1])


@pytest.mark.parametrize("t", [1, 2, 6, 11])
def test_candidate_evidence_and_weights_equal_the_dense_gaussian(t):
    law, rng = small_law(n_durations=[7.0, 9.0, 12.0])
    Y = rng.standard_normal((t, 2))
    stats = sl.prefix_stats(law, Y)
    ll, w = sl.candidate_loglik(law, stats, with_weights=True)
    for c, T in enumerate(law.durations):  # t = 11 runs past T = 7 and 9: the phase is clamped at the end
        mean, cov, A, Sigma = dense(law, T, t)
        y = Y.T.ravel()
        for k in range(3):
            assert np.isclose(ll[k, c], multivariate_normal(mean[k], cov).logpdf(y), rtol=1e-9, atol=1e-8)
            post = law.means[k].ravel() + Sigma @ A.T @ np.linalg.solve(cov, y - mean[k])
            np.testing.assert_allclose(w[k, c].ravel(), post, rtol=1e-7, atol=1e-8)


@pytest.mark.parametrize("coarsening", [None, 0.5, sl.COARSENING])
def test_the_predicted_rest_is_the_dense_conditional_mean(coarsening):
    law, rng = small_law(n_durations=[10.0])
    t, n = 4, 8  # frames 4..11: past the candidate's end at frame 9, the last posture held
    Y = rng.standard_normal((t, 2))
    rest = sl.predict_rest(law, sl.prefix_stats(law, Y), n, coarsening=coarsening)
    # the coarsened posterior: the prefix's likelihood raised to beta = alpha / (alpha + t), i.e. a Gaussian whose
    # residual covariance is divided by beta (the residual's AR(1) correlation, and so its decay, unchanged)
    beta = 1.0 if coarsening is None else coarsening / (coarsening + t)
    mean, cov, _, _ = dense(law._replace(var=law.var / beta), 10.0, t + n)
    past = np.concatenate([np.arange(t) + v * (t + n) for v in range(2)])
    future = np.concatenate([np.arange(t, t + n) + v * (t + n) for v in range(2)])
    for k in range(3):
        cond = mean[k][future] + cov[np.ix_(future, past)] @ np.linalg.solve(cov[np.ix_(past, past)],
                                                                              Y.T.ravel() - mean[k][past])
        np.testing.assert_allclose(rest[k], cond.reshape(2, n).T, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("coarsening", [None, sl.COARSENING])
def test_the_predicted_rest_mixes_the_candidates_by_their_dense_posterior(coarsening):
    law, rng = small_law(n_durations=[9.0, 11.0, 14.0])
    law = law._replace(log_duration_prior=np.log(np.array([[0.2, 0.5, 0.3], [0.6, 0.3, 0.1], [0.1, 0.1, 0.8]])))
    t, n = 5, 6
    Y = rng.standard_normal((t, 2))
    rest = sl.predict_rest(law, sl.prefix_stats(law, Y), n, coarsening=coarsening)
    beta = 1.0 if coarsening is None else coarsening / (coarsening + t)
    wide = law._replace(var=law.var / beta)
    past = np.concatenate([np.arange(t) + v * (t + n) for v in range(2)])
    future = np.concatenate([np.arange(t, t + n) + v * (t + n) for v in range(2)])
    for k in range(3):
        logq, conds = [], []
        for c, T in enumerate(law.durations):
            mean, cov, _, _ = dense(wide, T, t + n)
            y = Y.T.ravel()
            evidence = multivariate_normal(mean[k][past], cov[np.ix_(past, past)]).logpdf(y)
            logq.append(law.log_duration_prior[k, c] + evidence)
            conds.append(mean[k][future] + cov[np.ix_(future, past)] @ np.linalg.solve(cov[np.ix_(past, past)],
                                                                                    y - mean[k][past]))
        q = np.exp(np.array(logq) - np.max(logq))
        expected = (q / q.sum()) @ np.array(conds)
        np.testing.assert_allclose(rest[k], expected.reshape(2, n).T, rtol=1e-7, atol=1e-9)


def test_coarsening_moves_the_rest_from_the_exact_conditional_mean_towards_the_template_mean():
    law, rng = small_law(n_durations=[10.0])
    stats = sl.prefix_stats(law, 3.0 + rng.standard_normal((4, 2)))  # a prefix far from every template's mean
    prior = sl.predict_rest(law, sl.initial_stats(law), 12)[:, 4:]
    exact = sl.predict_rest(law, stats, 8, coarsening=None)
    gaps = [np.abs(sl.predict_rest(law, stats, 8, coarsening=a) - prior).max() for a in (1e-6, 1.0, 1e6)]
    assert gaps[0] < gaps[1] < gaps[2]  # alpha -> 0: the prior mean but for the last residual's decay
    np.testing.assert_allclose(sl.predict_rest(law, stats, 8, coarsening=1e9), exact, atol=1e-6)
    np.testing.assert_array_equal(sl.predict_rest(law, stats, 8, coarsening=np.inf), exact)
    for bad in (0.0, -1.0, np.nan, "three", "3", True):
        with pytest.raises(ValueError, match="coarsening must be a positive number"):
            sl.predict_rest(law, stats, 8, coarsening=bad)


def test_the_recognizer_predicts_the_rest_under_its_coarsening(model):
    model, _ = model
    x = two_shapes(np.random.default_rng(5))[0][:20]
    rests = {}
    for coarsening in (None, sl.COARSENING):
        rec = model.recognizer(coarsening=coarsening)
        for y in x:
            rec.update(y, posterior=False)
        stats = sl.prefix_stats(rec.law, (x - rec.law.mean) / rec.law.scale)
        np.testing.assert_allclose(rec.predict_rest_of(rec.state, 7),
                                   sl.predict_rest(rec.law, stats, 7, coarsening=coarsening), atol=1e-10)
        rests[coarsening] = rec.predict_rest_of(rec.state, 7)
    assert np.abs(rests[None] - rests[sl.COARSENING]).max() > 1e-6  # the option reaches the prediction
    assert model.recognizer().coarsening == sl.COARSENING
    with pytest.raises(ValueError, match="coarsening must be a positive number"):
        model.recognizer(coarsening=-2)
    with pytest.raises(ValueError, match="law='lgssm' takes only the options"):
        model.recognizer(law="lgssm", coarsening=3.0)


def test_the_shipped_coarsening_is_the_one_the_stated_procedure_chooses():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from rest_coarsening import choose, load_measurements

    alphas, table = load_measurements()
    assert choose(alphas, table, list(table)) == sl.COARSENING


@pytest.mark.parametrize("seed", range(4))
def test_one_factorisation_gives_the_log_determinant_and_every_quadratic(seed):
    # _logdet_and_quadratic against slogdet and solve, with the eigenvalue floor it is given set to the true one
    rng = np.random.default_rng(seed)
    c, q, K = 5, 6, 3
    X = rng.standard_normal((c, q, q))
    S = X @ np.swapaxes(X, 1, 2) + 1e-3 * np.eye(q)  # ill-conditioned on purpose
    x = 10.0 * rng.standard_normal((c, q, K))
    floor = float(np.min(np.linalg.eigvalsh(S)))
    logdet, quad = sl._logdet_and_quadratic(S, x, floor)
    np.testing.assert_allclose(logdet, np.linalg.slogdet(S)[1], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(quad, np.sum(x * np.linalg.solve(S, x), axis=1), rtol=1e-8)
    # the forms a read uses: S given as W = I - S, and every x_k given as x_k - shift with the shift apart
    shift = rng.standard_normal((c, q))
    logdet2, quad2 = sl._logdet_and_quadratic(np.eye(q) - S, x - shift[..., None], floor, identity_minus=True,
                                              shift=shift)
    np.testing.assert_allclose(logdet2, logdet, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(quad2, quad, rtol=1e-8)


def test_the_law_floors_every_eigenvalue_of_the_woodbury_matrix():
    # S = I - C^T A^-1 C >= I - C^T Psi C whatever the frames (A = Psi^-1 + G, G >= 0), whose eigenvalues are
    # those of (I + U^T Psi^-1 U)^-1
    law, rng = small_law()
    V, B, q = law.C.shape
    Cf = law.C.reshape(V * B, q)
    for scale in (0.0, 1e-3, 1.0, 1e3):
        G = np.zeros((V * B, V * B))
        for v in range(V):
            R = rng.standard_normal((B, B))
            G[v * B:(v + 1) * B, v * B:(v + 1) * B] = scale * R @ R.T
        A = np.diag(1.0 / law.psi.ravel()) + G
        S = np.eye(q) - Cf.T @ np.linalg.solve(A, Cf)
        assert np.min(np.linalg.eigvalsh(S)) >= law.s_floor * (1 - 1e-9)
    assert np.isclose(np.min(np.linalg.eigvalsh(np.eye(q) - Cf.T @ (law.psi.ravel()[:, None] * Cf))), law.s_floor)


def test_adding_frames_one_by_one_gives_the_batch_statistics():
    law, rng = small_law()
    Y = rng.standard_normal((13, 2))
    stats = sl.initial_stats(law)
    for y in Y:
        stats = sl.add_frame(law, stats, y)
    batch = sl.prefix_stats(law, Y)
    for a, b in zip(stats, batch):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_the_streamed_factors_and_evidence_equal_the_batch_after_hundreds_of_frames():
    law, rng = small_law(n_durations=[60.0, 250.0, 400.0])
    Y = np.cumsum(0.3 * rng.standard_normal((300, 2)), axis=0)  # a smooth, wandering movement
    running = sl.initial_evidence(law)
    for t, y in enumerate(Y, start=1):
        running = sl.add_frame_evidence(law, running, y)
        if t in (50, 61, 300):  # all three candidates kept; the first outlived; only the last left
            assert running.first == {50: 0, 61: 1, 300: 2}[t]
            batch = sl.prior_factors(law, running.stats, candidates=np.arange(running.first, 3))
            for name, a, b in zip(batch._fields, running.factors, batch):
                np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.max(np.abs(b)), err_msg=f"{name} at {t}")
    ll, log_q = sl.template_loglik(law, running)
    ll_batch, log_q_batch = sl.template_loglik(law, sl.prefix_stats(law, Y))
    np.testing.assert_allclose(ll, ll_batch, rtol=1e-9)  # ~1e3 nats: the rounding of 300 updates, alike for all k
    np.testing.assert_allclose(sl.posterior(law, ll), sl.posterior(law, ll_batch), atol=1e-10)
    np.testing.assert_allclose(np.exp(log_q), np.exp(log_q_batch), atol=1e-10)
    assert running.stats.s00 is None  # the stream does not keep the sums of outer products: they depend on t alone
    for a, b in zip(sl.with_grams(law, running.stats), sl.prefix_stats(law, Y)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-10)


def test_a_streams_tabled_bases_are_the_basis_functions_at_every_frame():
    # a stream reads its bases from a table up to the longest duration, cached and shared: equal to basis() at its
    # first and last rows and past every duration (the phase clamped), read-only, and a grid too long for a table
    # computes them anew
    T = np.array([3.0, 40.0, 700.0])
    for t in (0, 1, 2, 39, 40, 699, 700, 5000):
        np.testing.assert_array_equal(sl._basis_at(6, T, t), sl.basis(6, T, float(t)), err_msg=f"frame {t}")
    with pytest.raises(ValueError):
        sl._basis_at(6, T, 3)[0, 0] = 1.0
    long = np.array([10.0, 1e7])
    assert sl._basis_table(6, long) is None
    np.testing.assert_array_equal(sl._basis_at(6, long, 123456), sl.basis(6, long, 123456.0))


def test_a_stream_started_from_batch_statistics_carries_no_stale_sums():
    # the stream does not keep the sums of outer products; started from statistics that have them, it must drop
    # them rather than carry them forward unchanged, or with_grams would take stale sums for current ones
    law, rng = small_law(n_durations=[9.0, 12.0])
    Y = rng.standard_normal((7, 2))
    start = sl.prefix_stats(law, Y[:3])
    running = sl.RunningEvidence(stats=start, factors=sl.prior_factors(law, start))
    for y in Y[3:]:
        running = sl.add_frame_evidence(law, running, y)
    for a, b in zip(sl.with_grams(law, running.stats), sl.prefix_stats(law, Y)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_a_streamed_frame_leaves_the_state_it_came_from_as_it_was():
    # a Drake context's clones share the recogniser's state object: advancing one must not change the others
    import copy

    law, rng = small_law(n_durations=[9.0, 12.0])
    running = sl.initial_evidence(law)
    for y in rng.standard_normal((5, 2)):
        before = copy.deepcopy(running)
        after = sl.add_frame_evidence(law, running, y)
        for old, kept in zip(list(before.stats) + list(before.factors), list(running.stats) + list(running.factors)):
            np.testing.assert_array_equal(old, kept)
        running = after


def test_the_stream_equals_the_batch_at_every_frame_as_candidates_are_outlived_and_skipped():
    # reads at t = T_c exactly, past the longest candidate, and with a candidate no template's prior scores (the
    # live candidates then not one run): the streamed evidence, duration posterior and exact predicted rest are the
    # batch ones of the same prefix. This law's unique variances sit at their floor (m^T Sigma^-1 m ~ 1e5-1e6), the
    # case where the evidence's rounding is largest (docs/math.md §18.5): 1e-8, the streaming bar
    law, rng = small_law(n_durations=[5.0, 8.0, 9.0, 12.0, 15.0])
    prior = np.log(np.full((3, 5), 0.25))
    prior[:, 2] = 2 * sl.PRIOR_FLOOR  # T = 9 is never scored
    law = law._replace(log_duration_prior=prior)
    Y = np.cumsum(0.3 * rng.standard_normal((17, 2)), axis=0)
    running = sl.initial_evidence(law)
    for t in range(1, len(Y) + 1):
        running = sl.add_frame_evidence(law, running, Y[t - 1])
        batch = sl.prefix_stats(law, Y[:t])
        assert running.first == min(int(np.searchsorted(law.durations, t)), 4)
        for a, b in zip(sl.template_loglik(law, running), sl.template_loglik(law, batch)):
            np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8, err_msg=f"after {t} frames")
        np.testing.assert_allclose(sl.predict_rest(law, running, 3, coarsening=None),
                                   sl.predict_rest(law, batch, 3, coarsening=None), rtol=1e-9, atol=1e-9,
                                   err_msg=f"after {t} frames")
    assert 2 not in sl.live_candidates(law, 3) and list(sl.live_candidates(law, 3)) == [0, 1, 3, 4]


def test_a_movement_in_progress_keeps_only_the_durations_it_can_still_have():
    law, rng = small_law(n_durations=[5.0, 9.0, 12.0])
    stats = sl.prefix_stats(law, rng.standard_normal((8, 2)))
    _, log_q = sl.template_loglik(law, stats)
    assert np.all(np.exp(log_q[:, 0]) == 0) and np.allclose(np.exp(log_q).sum(axis=1), 1)
    longer = sl.prefix_stats(law, rng.standard_normal((20, 2)))  # longer than every candidate: the longest lives
    assert np.allclose(np.exp(sl.template_loglik(law, longer)[1][:, -1]), 1)


def two_shapes(rng, n=6, T=40):
    t = np.linspace(0, 1, T)
    a = [np.c_[np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)] + 0.05 * rng.standard_normal((T, 2)) for _ in range(n)]
    b = [np.c_[t ** 2, -t] + 0.05 * rng.standard_normal((T, 2)) for _ in range(n)]
    return a + b


@pytest.fixture(scope="module")
def model():
    seqs = two_shapes(np.random.default_rng(0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=20, random_state=0).fit(seqs), seqs


def test_the_streaming_posterior_is_recognize_proba_of_the_prefix(model):
    m, seqs = model
    rec = m.recognizer()
    for t, frame in enumerate(seqs[7][:30], start=1):
        p = rec.update(frame)
        if t in (1, 2, 10, 30):
            np.testing.assert_allclose(p, m.recognize_proba([seqs[7][:t]], ended=False)[0], rtol=0, atol=1e-8)
    np.testing.assert_allclose(rec.finish(), m.recognize_proba([seqs[7][:30]])[0], rtol=0, atol=1e-12)


def test_a_slower_performance_is_recognised_by_its_shape(model):
    m, seqs = model
    rng = np.random.default_rng(5)
    t = np.linspace(0, 1, 52)  # 30 % slower than every training recording
    slow = [np.c_[np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)] + 0.05 * rng.standard_normal((52, 2)),
            np.c_[t ** 2, -t] + 0.05 * rng.standard_normal((52, 2))]
    expected = [np.bincount(m.predict(seqs[:6])).argmax(), np.bincount(m.predict(seqs[6:])).argmax()]
    assert list(np.argmax(m.recognize_proba(slow), axis=1)) == expected


def test_the_shape_data_loads_back_exactly(model, tmp_path):
    m, seqs = model
    m.save(tmp_path / "m.npz")
    back = BayesianLGSSMMixture.load(tmp_path / "m.npz")
    for a, b in zip(m.shape_data_, back.shape_data_):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m.recognize_proba(seqs[:3], ended=False), back.recognize_proba(seqs[:3], ended=False))


def test_bad_laws_and_models_are_named(model):
    m, _ = model
    with pytest.raises(ValueError, match="law must be"):
        m.recognizer(law="hmm")
    with pytest.raises(ValueError, match="takes only the option 'coarsening'"):
        m.recognizer(durations=[3, 4])
    old = BayesianLGSSMMixture.__new__(BayesianLGSSMMixture)
    old.__dict__.update({k: v for k, v in m.__dict__.items() if k != "shape_data_"})
    assert type(old.recognizer()).__name__ == "TemplateRecognizer"  # a model saved without shape data
    with pytest.raises(ValueError, match="no shape data"):
        old.recognizer(law="shape")
    with pytest.raises(ValueError, match="no training recording"):
        sl.shape_law(m.shape_data_, np.zeros(len(m.shape_data_.log_durations), dtype=int), 2)


def test_the_shape_laws_follow_a_recut_and_come_back(model):
    m, seqs = model
    before = m.shape_law()
    K = m.n_templates_
    try:
        m.recut(1)
        one = m.shape_law()
        assert one.n_templates == 1 and np.allclose(m.recognize_proba(seqs[:3]), 1.0)
        np.testing.assert_allclose(one.means[0], m.shape_data_.weights.mean(axis=0))
    finally:
        m.recut(K)
    again = m.shape_law()
    for a, b in zip(before, again):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad, message", [
    ([np.zeros((5, 3))], "columns|obs_dim|dimension"),
    ([np.full((5, 2), np.nan)], "NaN|finite"),
    ([np.zeros((1, 2))], "length|time steps|at least"),
])
def test_bad_recordings_are_named(model, bad, message):
    m, _ = model
    with pytest.raises(ValueError, match=message):
        m.recognize_proba(bad)


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=hnp.arrays(np.float64, st.tuples(st.integers(1, 60), st.just(2)),
                         elements=st.floats(-1e6, 1e6, allow_nan=False)))
def test_any_finite_prefix_gives_a_posterior(model, frames):
    m, _ = model
    p = m.recognize_proba([frames], ended=False)[0]
    assert np.all(np.isfinite(p)) and np.isclose(p.sum(), 1.0) and np.all(p >= 0)
    rec = m.recognizer()
    for y in frames:
        rec.update(y, posterior=False)
    streamed = rec.template_posterior()
    assert np.all(np.isfinite(streamed)) and np.isclose(streamed.sum(), 1.0) and np.all(streamed >= 0)
    if np.max(np.abs(frames)) < 100:  # the streamed inverse blocks round differently: nats, not bits, at 1e6
        np.testing.assert_allclose(streamed, p, atol=1e-8)
    if len(frames) >= 2:
        q = m.recognize_proba([frames])[0]
        assert np.all(np.isfinite(q)) and np.isclose(q.sum(), 1.0)
