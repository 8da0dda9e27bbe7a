"""The streaming recogniser (docs/math.md §17) against the batch E-step: posteriors of prefixes, the phase
marginal against its brute-force sum over durations, the predicted rest against the generative mean, errors."""

import warnings

import numpy as np
import pytest
from learn_helpers import dense_joint
from scipy.special import logsumexp
from sklearn.exceptions import NotFittedError

from balero.learn import LEARNERS, BayesianLGSSMMixture, engine, parameters
from balero.learn.data import Standardisation, pack_sequences
from balero.learn.phase import resampling_matrix
from balero.learn.streaming import TemplateRecognizer, phase_candidate_loglik


def _movements(rng, n_per=5, lengths=(30, 45)):
    """Two kinds of noisy 4-D movements (a slow and a fast oscillation, the second half velocities), of varied
    lengths."""
    seqs, labels = [], []
    for label, freq in enumerate((1.0, 2.5)):
        for _ in range(n_per):
            T = int(rng.integers(*lengths))
            u = np.linspace(0, 1, T)[:, None]
            q = np.hstack([np.sin(2 * np.pi * freq * u + 0.3), np.cos(np.pi * freq * u)])
            v = np.gradient(q, axis=0) * 20.0
            seqs.append(np.hstack([q, v]) + 0.05 * rng.standard_normal((T, 4)))
            labels.append(label)
    return seqs, np.array(labels)


def _fit(seqs, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BayesianLGSSMMixture(n_components=3, hidden_dim=3, max_iter=15, mu_refine_iter=5, random_state=0,
                                    **kw).fit(seqs)


@pytest.fixture(scope="module")
def data():
    return _movements(np.random.default_rng(24))


@pytest.fixture(scope="module")
def time_model(data):
    return _fit(data[0])


@pytest.fixture(scope="module")
def phase_model(data):
    return _fit(data[0], **{**LEARNERS["phase"], "phase_frames": 12}, velocity_columns=[2, 3])


def _batch_component_posterior(model, seq):
    """q(component | seq) as predict_proba forms it: the model's per-component L plus log weights, normalised (on a
    model without templates grouping components it is predict_proba itself, which the first test checks)."""
    lw = model._loglik([seq])[0] + np.log(model.weights_)
    return np.exp(lw - logsumexp(lw))


def _assert_stream_matches_batch(model, seq, checks):
    rec = model.recognizer(law="lgssm")
    for t in range(len(seq)):
        rec.update(seq[t])
        if t + 1 in checks:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                batch = _batch_component_posterior(model, seq[: t + 1])
                L = model._loglik([seq[: t + 1]])[0]
            np.testing.assert_allclose(rec.component_posterior(), batch, rtol=0, atol=1e-8)
            np.testing.assert_allclose(rec.component_loglik_of(rec.state), L, rtol=1e-10, atol=1e-8)


def test_the_streaming_posterior_is_predict_proba_of_every_prefix(time_model, data):
    seq = data[0][7]
    _assert_stream_matches_batch(time_model, seq, set(range(1, len(seq) + 1)))
    if not hasattr(time_model, "template_of_"):  # one component per template: predict_proba is over components
        rec = time_model.recognizer(law="lgssm")
        for t, y in enumerate(seq):
            posterior = rec.update(y)
            np.testing.assert_allclose(posterior, time_model.predict_proba([seq[: t + 1]])[0], atol=1e-8)


@pytest.mark.parametrize("kw", [dict(likelihood_power=0.3), dict(evidence_frames=10.0), dict(mu_mode="bayes")])
def test_tempered_and_bayes_mu_models_stream_as_their_batch(data, kw):
    model = _fit(data[0], **kw)
    seq = data[0][2]
    _assert_stream_matches_batch(model, seq, {1, 2, 5, 11, 20, len(seq)})


def test_steady_state_and_frames_beyond_the_training_length(time_model, data):
    rec = time_model.recognizer(law="lgssm")
    assert rec._bank.t_steady < len(data[0][0])  # the stream runs into the Riccati steady state
    seq = np.concatenate([data[0][0], data[0][1]])  # longer than any training sequence
    with pytest.warns(UserWarning, match="training length"):
        _assert_stream_matches_batch(time_model, seq, {len(seq) - 1, len(seq)})


def test_filtered_mean_is_the_dense_joint_gaussians(time_model, data):
    """The continuing filtered mean after t frames is the mean of h_{t-1} in the dense q(h) of t frames with S_A on
    every step (the movement goes on), so the first predicted frame is B (A f + mu_t) in recorded units."""
    seq = data[0][3]
    t = 9
    rec = time_model.recognizer(law="lgssm")
    for y in seq[:t]:
        rec.update(y)
    aug = parameters.expected_model(time_model.predictive_posterior(), time_model.hyper_)
    going_on = aug._replace(S_B=aug.S_B + aug.S_A)  # S_A on the last step too
    v = (seq[:t] - time_model.mean_) / time_model.scale_
    for k in range(len(time_model.weights_)):
        # dense_joint leaves S_A off the last step: add it there through S_B, and take it off the others
        model_k = going_on._replace(S_A=np.zeros_like(aug.S_A))
        mean, _, _ = dense_joint(model_k, v, k)
        np.testing.assert_allclose(rec.state.f[k], mean[-1], atol=1e-9)
        h_next = aug.A[k] @ mean[-1] + aug.mu[k, t]
        first = (aug.B[k] @ h_next) * time_model.scale_ + time_model.mean_
        np.testing.assert_allclose(rec.predict_rest_of(rec.state, 1)[k, 0], first, atol=1e-9)


def test_before_any_frame_the_rest_is_the_template_mean(time_model, phase_model):
    for model in (time_model, phase_model):
        for k in range(len(model.weights_)):
            T = int(model.n_timesteps_[k])
            kw = dict(durations=[T]) if model.time_base == "phase" else {}
            rec = model.recognizer(law="lgssm", **kw)
            expected, _ = model.sample(1, component=k, noise=False)
            np.testing.assert_allclose(rec.predict_rest_of(rec.state, T)[k], expected[0], atol=1e-9)
            np.testing.assert_allclose(rec.component_posterior(), model.weights_)


def _phase_brute_force(model, rec, prefix):
    """(K, D) each candidate duration's term of the phase marginal, from the batch E-step on the prefix resampled
    as a movement of that duration, cut to the phase steps it covers (docs/math.md §17.3)."""
    grid, M, t = rec._grid, model.phase_frames, len(prefix)
    out = np.full((len(model.weights_), grid.T.size), -np.inf)
    for d, Td in enumerate(grid.T):
        if Td < t:
            continue
        y = prefix.copy()
        y[:, model._velocity_index(y.shape[1])] *= Td - 1
        z = np.zeros((Td, y.shape[1]))
        z[:t] = (y - model.mean_) / model.scale_
        J = int(np.sum(np.linspace(0.0, Td - 1.0, M) <= t - 1))  # the phase steps within the prefix
        x = (resampling_matrix(Td, M) @ z)[:J]
        packed, _ = pack_sequences([x], Standardisation(np.zeros(y.shape[1]), np.ones(y.shape[1])))
        L, _ = engine.e_step(packed, model.predictive_posterior(), model.hyper_, 8, (model.merge_tol, model.steady_state_tol),
                             keep_covariances=False)
        beta = engine.likelihood_power(np.array([J]), model.evidence_frames, model.likelihood_power)[0]
        # docs/math.md §17.2: the candidate's evidence against the mixture's at the same candidate
        lw = np.log(model.weights_)
        out[:, d] = grid.log_prior[:, d] + beta * L[0] - logsumexp(beta * L[0] + lw)
    return out


def test_phase_stream_is_the_brute_force_marginal_over_durations(phase_model, data):
    seq = data[0][6]
    rec = phase_model.recognizer(law="lgssm", durations=[20, 31, 38, len(seq), 60, 90])
    for t in range(len(seq)):
        rec.update(seq[t])
        if t + 1 in {1, 2, 7, 19, 20, 21, 33, len(seq)}:
            terms = _phase_brute_force(phase_model, rec, seq[: t + 1])
            lw = logsumexp(terms, axis=1) + np.log(phase_model.weights_)
            np.testing.assert_allclose(rec.component_posterior(), np.exp(lw - logsumexp(lw)), atol=1e-8)
            beta = engine.likelihood_power(np.maximum(rec.state.J, 1), None, 1.0)
            streamed = phase_candidate_loglik(rec._bank, rec._grid, rec.state, beta, np.log(phase_model.weights_))
            np.testing.assert_array_equal(np.isfinite(streamed), np.isfinite(terms))
            np.testing.assert_allclose(streamed[np.isfinite(terms)], terms[np.isfinite(terms)], rtol=1e-10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        np.testing.assert_allclose(rec.finish(), np.bincount(rec.template_of, _batch_component_posterior(
            phase_model, seq), minlength=rec.n_templates), atol=1e-12)


def test_templates_sum_their_components(time_model, data):
    rec = time_model.recognizer(law="lgssm")
    K = len(time_model.weights_)
    rec.template_of = np.arange(K) // 2  # as a model whose templates group components pairwise
    rec.n_templates = int(rec.template_of.max()) + 1
    for y in data[0][4][:12]:
        post = rec.update(y)
    comp = rec.component_posterior()
    np.testing.assert_allclose(post, np.bincount(np.arange(K) // 2, weights=comp))
    rest = rec.predict_rest(5)
    assert rest.shape == (rec.n_templates, 5, 4)
    per_comp = rec.predict_rest_of(rec.state, 5)
    w = comp[:2] / comp[:2].sum()
    np.testing.assert_allclose(rest[0], w[0] * per_comp[0] + w[1] * per_comp[1])


def test_bad_frames_and_unfitted_models_are_named(time_model):
    with pytest.raises(NotFittedError):
        BayesianLGSSMMixture().recognizer()
    rec = time_model.recognizer(law="lgssm")
    with pytest.raises(ValueError, match=r"shape \(3,\), expected \(4,\)"):
        rec.update(np.zeros(3))
    with pytest.raises(ValueError, match="non-finite value .* column 2"):
        rec.update(np.array([0.0, 0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="overflows once standardised .*column 0"):
        rec.update(np.array([-1.7e308, 0.0, 0.0, 0.0]))
    assert rec.n_frames_seen == 0  # a refused frame leaves the stream as it was
    with pytest.raises(ValueError, match="n_frames"):
        rec.predict_rest(-1)
    with pytest.raises(ValueError, match="finish needs at least 2 frames"):
        rec.finish()



def test_bad_durations_are_named(phase_model):
    with pytest.raises(ValueError, match="durations must be frame counts >= 2"):
        TemplateRecognizer(phase_model, durations=[1, 30])
