"""Issue 13, cases 3 and 4: scaling is decided per column, and values whose squares overflow are refused."""

import numpy as np
import pytest
from learn_helpers import lgssm_clusters

from balero.learn import BayesianLGSSMMixture
from balero.learn.data import fit_standardisation, validate_sequences


@pytest.fixture(scope="module")
def seqs():
    return lgssm_clusters(np.random.default_rng(5), n_clusters=2, n_per=3, T=12, H=2, V=3)[0]


@pytest.fixture(scope="module")
def model(seqs):
    return BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=2, random_state=0, verbose=0).fit(seqs)


def test_one_offset_column_does_not_switch_off_the_scaling_of_the_others():
    rng = np.random.default_rng(0)
    stamps = 1.7e15 + 5000.0 * np.arange(200)  # microsecond timestamps
    x = np.column_stack([stamps, 0.03 * rng.standard_normal(200), np.full(200, 2.5)])
    st = fit_standardisation(validate_sequences([x]))
    np.testing.assert_allclose(st.scale[1], x[:, 1].std())
    assert 0.02 < st.scale[1] < 0.04
    np.testing.assert_allclose(st.scale[0], stamps.std())
    assert st.scale[2] == 1.0  # truly constant: maps to 0, not NaN


def test_an_all_zero_column_keeps_scale_one():
    x = np.column_stack([np.zeros(10), np.arange(10.0)])
    assert fit_standardisation([x]).scale[0] == 1.0


def test_a_tiny_but_varying_column_is_scaled_relative_to_itself():
    x = np.column_stack([1e-13 * np.sin(np.arange(50.0)), np.arange(50.0)])
    st = fit_standardisation([x])
    np.testing.assert_allclose(st.scale[0], x[:, 0].std())


@pytest.mark.parametrize("factor, entry", [(1.0, 1e300), (1e200, None)])
def test_fit_refuses_values_whose_squares_overflow(seqs, factor, entry):
    bad = [s * factor for s in seqs]
    if entry is not None:
        bad[2] = bad[2].copy()
        bad[2][5, 1] = entry
    expected = r"sequence 2 .*time step 5, column 1" if entry is not None else r"sequence 0 .*column"
    with pytest.raises(ValueError, match=expected):
        BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=2, verbose=0).fit(bad)


@pytest.mark.parametrize("method", ["predict", "score_samples", "predict_proba"])
def test_inference_refuses_values_whose_squares_overflow(model, seqs, method):
    bad = [s.copy() for s in seqs[:2]]
    bad[1][3, 2] = 1e300
    with pytest.raises(ValueError, match=r"sequence 1 .*time step 3, column 2"):
        getattr(model, method)(bad)


def test_inference_refuses_values_that_overflow_once_standardised(model, seqs):
    model2 = BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=2, random_state=0, verbose=0)
    model2 = model2.fit([s * 1e-10 for s in seqs])  # scale ~1e-10: a raw 1e145 is ~1e155 standard deviations
    bad = [seqs[0] * 1e-10]
    bad[0] = bad[0].copy()
    bad[0][4, 0] = 1e145
    with pytest.raises(ValueError, match=r"sequence 0 .*standardised.*time step 4, column 0"):
        model2.score_samples(bad)


def test_sample_refuses_an_absurd_size(model):
    with pytest.raises(ValueError, match="n_timesteps=10000000000"):
        model.sample(1, component=0, n_timesteps=10**10)
    with pytest.raises(ValueError, match="n_samples"):
        model.sample(10**300, component=0, n_timesteps=2)
    from balero.learn.data import MAX_SAMPLE_VALUES

    assert MAX_SAMPLE_VALUES >= 10**8  # a study's requests (thousands of 300-step samples) stay far below
