"""Phase-indexed templates and the coarsened likelihood (docs/math.md §15): the pieces against brute force, the
bound's ascent, and the behaviour the model is for (distinct shapes split, tempo and onset variation kept)."""

import warnings

import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import adjusted_rand_score

from balero.learn import LEARNERS, BayesianLGSSMMixture, engine
from balero.learn.data import fit_standardisation, pack_sequences
from balero.learn.phase import fit_duration_law, resampling_matrix, to_phase
from balero.learn.settings import fit_settings


def test_resampling_is_linear_interpolation_on_the_phase_grid():
    rng = np.random.default_rng(0)
    for n_from, n_to in [(7, 7), (7, 20), (20, 7), (2, 5), (100, 333)]:
        R = resampling_matrix(n_from, n_to)
        x = rng.standard_normal(n_from)
        expected = np.interp(np.linspace(0, 1, n_to), np.linspace(0, 1, n_from), x)
        np.testing.assert_allclose(R @ x, expected, atol=1e-12)
        np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(resampling_matrix(9, 9), np.eye(9))
    seqs = [rng.standard_normal((T, 3)) for T in (5, 12)]
    out = to_phase(seqs, 8)
    assert [o.shape for o in out] == [(8, 3), (8, 3)]
    np.testing.assert_allclose([o[0] for o in out], [s[0] for s in seqs])  # first and last frames are kept
    np.testing.assert_allclose([o[-1] for o in out], [s[-1] for s in seqs])


def test_duration_law_is_the_normal_gamma_posterior_by_quadrature():
    """Posterior mean of m and the predictive density against brute-force integration on a (m, log tau) grid."""
    rng = np.random.default_rng(1)
    x = np.log(rng.integers(80, 160, size=6).astype(float))
    r = rng.dirichlet([1, 1], size=6)
    law = fit_duration_law(r, x)
    m0, k0, a0, b0 = x.mean(), 1.0, 1.0, max(x.var(), 1e-4)
    m = np.linspace(x.mean() - 3.0, x.mean() + 3.0, 3001)[:, None]
    log_tau = np.linspace(np.log(1e-3), np.log(1e5), 3001)[None, :]
    tau = np.exp(log_tau)
    x_new = np.log(120.0)
    for k in range(2):
        log_joint = (stats.gamma.logpdf(tau, a0, scale=1 / b0) + log_tau  # density in log tau
                     + stats.norm.logpdf(m, m0, 1 / np.sqrt(k0 * tau))
                     + sum(r[n, k] * stats.norm.logpdf(x[n], m, 1 / np.sqrt(tau)) for n in range(x.size)))
        w = np.exp(log_joint - log_joint.max())
        Z = w.sum()
        assert (w * m).sum() / Z == pytest.approx(law.m[k], abs=1e-6)
        pred = (w * stats.norm.pdf(x_new, m, 1 / np.sqrt(tau))).sum() / Z
        assert np.exp(law.log_predictive(np.array([x_new]))[0, k]) == pytest.approx(pred, rel=1e-4)


def _two_shapes(rng, n_per=8, tempo=0.1, shift=4, same_shape=False):
    """Sequences from one linear dynamics (a damped 2-D system observed in 3-D) driven through one of two shapes:
    shape 0 pushes along the first axis, then the second; shape 1 in the opposite order. Every sequence has its own
    tempo (+-``tempo``) and onset (up to ``shift`` frames of rest before it starts)."""
    C = rng.standard_normal((3, 2))
    seqs, labels = [], []
    for label in range(2):
        for _ in range(n_per):
            T = int(round(60 * (1 + rng.uniform(-tempo, tempo))))
            onset = int(rng.integers(0, shift + 1))
            u = np.linspace(0, 1, T)
            first, second = np.sin(np.pi * np.clip(2 * u, 0, 1)) ** 2, np.sin(np.pi * np.clip(2 * u - 1, 0, 1)) ** 2
            order = 0 if (same_shape or label == 0) else 1
            drive = np.stack([first, second] if order == 0 else [second, first], axis=1)
            h = np.zeros(2)
            xs = []
            for t in range(T):
                h = 0.8 * h + 0.5 * drive[t]
                xs.append(C @ h)
            x = np.concatenate([np.zeros((onset, 3)), np.array(xs)])
            seqs.append(x + 0.05 * rng.standard_normal(x.shape))
            labels.append(label)
    return seqs, np.array(labels)


def _fit(seqs, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BayesianLGSSMMixture(n_components=6, hidden_dim=4, max_iter=80, n_init=2, random_state=0,
                                    **{**LEARNERS["phase"], **kw}).fit(seqs)


def test_two_shapes_of_the_same_dynamics_are_two_templates():
    seqs, labels = _two_shapes(np.random.default_rng(3))
    model = _fit(seqs)
    assert model.n_templates_ == 2
    assert adjusted_rand_score(labels, model.predict(seqs)) == 1.0


def test_one_shape_with_shifted_onsets_and_tempo_stays_one_template():
    seqs, _ = _two_shapes(np.random.default_rng(4), same_shape=True)
    model = _fit(seqs)
    assert model.n_templates_ == 1


def test_the_coarsened_bound_never_drops_and_power_one_is_the_full_likelihood():
    seqs, _ = _two_shapes(np.random.default_rng(5), n_per=4)
    coarse = _fit(seqs, evidence_frames=10.0)
    b = np.asarray(coarse.lower_bounds_)
    ok = np.diff(b) >= -1e-9 * np.abs(b[1:])
    ok[[i for i in coarse.prune_iterations_ if i < ok.size]] = True
    assert ok.all() and coarse.bound_decreases_ == []
    full = _fit(seqs, evidence_frames=None)
    same = _fit(seqs, evidence_frames=1e9)  # beta = min(1, c / T) = 1
    assert full.lower_bounds_ == same.lower_bounds_


def test_the_coarsened_assignments_are_the_exact_coordinate_optimum():
    """q(z^n) after a sweep maximises the coarsened F over q(z^n) with the others fixed (brute force on a grid)."""
    seqs, _ = _two_shapes(np.random.default_rng(6), n_per=3)
    model = BayesianLGSSMMixture(n_components=2, hidden_dim=3, max_iter=3, random_state=0,
                                 **{**LEARNERS["phase"], "evidence_frames": 5.0})
    settings = fit_settings(model)
    seqs = to_phase(seqs, model.phase_frames)
    data, _ = pack_sequences(seqs, fit_standardisation(seqs))
    state = engine.run_restart(data, settings, engine.initial_restart(data, settings, 2, np.random.default_rng(0)), 2)
    L, r, post, hyper = state.L, state.r, state.post, state.hyper
    beta = engine.likelihood_power(data.lengths, 5.0)
    raw, _ = engine.e_step(data, post, hyper, 8, (settings.merge_tol, settings.steady_state_tol))
    np.testing.assert_allclose(L, raw * beta[:, None], rtol=1e-10)  # the state's L is the coarsened one
    from balero.learn.assignments import update_responsibilities

    swept = update_responsibilities(L, r, state.gamma, state.K0).r
    n = 0

    def F(p):
        trial = swept.copy()
        trial[n] = [p, 1 - p]
        return engine.lower_bound(L, trial, post, hyper, state.gamma, state.K0, settings.priors)

    grid = np.linspace(1e-6, 1 - 1e-6, 2001)
    best = grid[np.argmax([F(p) for p in grid])]
    assert swept[n, 0] == pytest.approx(best, abs=1e-3)


def test_phase_samples_play_back_at_the_nominal_duration_and_the_duration_law():
    seqs, _ = _two_shapes(np.random.default_rng(7), n_per=5)
    model = _fit(seqs)
    lengths = np.array([len(s) for s in seqs])
    assert lengths.min() <= model.n_timesteps_.min() and model.n_timesteps_.max() <= lengths.max()
    k = 0
    X, _ = model.sample(3, component=k, random_state=0)
    assert X.shape == (3, model.n_timesteps_[k], 3)
    # the noise-free movement is the phase rollout mapped to time
    mean, _ = model.sample(1, component=k, noise=False)
    phase_mean = model._draw(k, model.phase_frames, np.random.default_rng(0), False, False)
    np.testing.assert_allclose(mean[0], model.time_map(k) @ phase_mean * model.scale_ + model.mean_, atol=1e-12)
    T = model.sample_durations(400, k, random_state=1)
    members = lengths[model.predict(seqs) == k]
    assert abs(np.median(T) - np.exp(np.log(members).mean())) < 0.1 * members.mean()
    longer, _ = model.sample(1, component=k, n_timesteps=int(2 * model.n_timesteps_[k]), noise=False)
    np.testing.assert_allclose(longer[0, [0, -1]], mean[0, [0, -1]], atol=1e-9)  # same movement, slower


def test_learners_name_the_defaults_the_paper_and_the_phase_model():
    from balero.cli import LEARNER_NAMES

    assert LEARNERS["paper"] == dict(time_base="time", evidence_frames=None, likelihood_power=1.0, mu_mode="free",
                                     template_rule="components")
    params = BayesianLGSSMMixture().get_params()
    assert {k: params[k] for k in LEARNERS["time"]} == LEARNERS["time"]
    assert set(LEARNER_NAMES) == set(LEARNERS)


def _angles_and_velocities(rng, n=10, tempo=0.2):
    """One shape recorded at different tempos: 2 angle columns, then their velocities per frame (the
    derivative of the angles, as a recording's velocity estimate is)."""
    seqs = []
    for _ in range(n):
        T = int(round(80 * (1 + rng.uniform(-tempo, tempo))))
        u = np.linspace(0, 1, T)
        q = np.stack([np.sin(np.pi * u) ** 2, 0.5 * np.sin(2 * np.pi * u)], axis=1)
        q = q + 0.002 * rng.standard_normal(q.shape)
        seqs.append(np.hstack([q, np.gradient(q, axis=0)]))
    return seqs


@pytest.mark.parametrize("duration_factor", [1.0, 0.6, 1.7])
def test_phase_velocities_stay_the_derivative_of_the_angles_at_any_duration(duration_factor):
    """With velocity_columns, a movement played over T frames has velocities that are its angles' derivative per
    frame; without, they keep the members' magnitudes whatever T, so at 0.6 or 1.7 times the nominal duration
    they are off by the same factor."""
    seqs = _angles_and_velocities(np.random.default_rng(8))

    def played(**kw):
        model = BayesianLGSSMMixture(n_components=1, hidden_dim=3, max_iter=40, random_state=0,
                                     **{**LEARNERS["phase"], **kw}).fit(seqs)
        T = int(round(duration_factor * model.n_timesteps_[0]))
        X, _ = model.sample(1, component=0, n_timesteps=T, noise=False)
        q, v = X[0, :, :2], X[0, :, 2:]
        return np.sqrt(np.mean((v - np.gradient(q, axis=0)) ** 2) / np.mean(v ** 2)), model, T  # relative RMS

    err, model, T = played(velocity_columns=[2, 3])
    assert err < 0.03
    # the conditioning path: generative_parameters' scale and mean play the phase rollout at the nominal duration
    p = model.generative_parameters(0)
    mean, _ = model.sample(1, component=0, noise=False)
    phase_mean = model._draw(0, model.phase_frames, np.random.default_rng(0), False, False)
    np.testing.assert_allclose(mean[0], p["time_map"] @ phase_mean * p["scale"] + p["mean"], atol=1e-12)
    # and recognition sees the members' velocities in the same per-movement units
    assert np.all(np.isfinite(model.score_samples(seqs)))
    if duration_factor != 1.0:
        err_plain, _, _ = played()
        assert err_plain > 0.3


def test_velocity_columns_are_checked():
    seqs = _angles_and_velocities(np.random.default_rng(9), n=3)
    for bad, match in [([4], "outside"), ([2, 2], "repeats"), ("23", "sequence"), ([2.5], "integer")]:
        with pytest.raises(ValueError, match=match):
            BayesianLGSSMMixture(n_components=1, hidden_dim=2, max_iter=2, velocity_columns=bad).fit(seqs)


def test_a_likelihood_power_is_the_coarsening_of_equal_lengths_and_keeps_the_ascent():
    """On the phase grid every sequence has phase_frames frames, so a power beta is evidence_frames = beta M; under
    time it tempers sequences of any length, and the bound still never drops."""
    seqs, _ = _two_shapes(np.random.default_rng(10), n_per=4)
    powered = _fit(seqs, likelihood_power=0.25)
    capped = _fit(seqs, evidence_frames=0.25 * 100)
    assert powered.lower_bounds_ == capped.lower_bounds_
    tempered = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=30, random_state=0,
                                    likelihood_power=0.3).fit(seqs)
    b = np.asarray(tempered.lower_bounds_)
    ok = np.diff(b) >= -1e-9 * np.abs(b[1:])
    ok[[i for i in tempered.prune_iterations_ if i < ok.size]] = True
    assert ok.all() and tempered.bound_decreases_ == []
    full = BayesianLGSSMMixture(n_components=4, hidden_dim=3, max_iter=30, random_state=0).fit(seqs)
    assert not np.allclose(full.lower_bounds_[-1], tempered.lower_bounds_[-1])
    for bad in (0.0, 1.5, -1, "x"):
        with pytest.raises(ValueError, match="likelihood_power"):
            BayesianLGSSMMixture(likelihood_power=bad).fit(seqs)

