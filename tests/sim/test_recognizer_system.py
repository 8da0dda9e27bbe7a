"""TemplateRecognizerSystem, dut style: named ports and sizes, outputs against the API's recogniser and the batch
posterior after frames fed through a fixed input, a failed update on a bad frame; the replay caption."""

import warnings

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from balero.learn import BayesianLGSSMMixture
from balero.sim.recognizer_system import TemplateRecognizerSystem, recognition_caption, recognize_movement


@pytest.fixture(scope="module")
def model_and_data():
    rng = np.random.default_rng(5)
    seqs = []
    for freq in (1.0, 2.5):
        for _ in range(4):
            T = int(rng.integers(30, 40))
            u = np.linspace(0, 1, T)[:, None]
            q = np.hstack([np.sin(2 * np.pi * freq * u), np.cos(np.pi * freq * u)])
            seqs.append(np.hstack([q, 20.0 * np.gradient(q, axis=0)]) + 0.05 * rng.standard_normal((T, 4)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BayesianLGSSMMixture(n_components=2, hidden_dim=3, max_iter=10, mu_refine_iter=3,
                                     random_state=0).fit(seqs)
    return model, seqs


def _feed(dut, frames):
    """Simulate ``dut`` alone, fixing ``observed_state`` to frame k for the update at t = k / rate."""
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    port = dut.get_observed_state_input_port()
    port.FixValue(context, frames[0])
    simulator.Initialize()
    for k in range(1, len(frames) + 1):
        simulator.AdvanceTo((k - 0.5) * dut.period)  # past the update at (k - 1) / rate
        if k < len(frames):
            port.FixValue(context, frames[k])
    return context


def test_ports_are_named_and_sized(model_and_data):
    model, _ = model_and_data
    dut = TemplateRecognizerSystem(model, sample_rate=100.0, horizon=7)
    assert dut.num_input_ports() == 1 and dut.num_output_ports() == 2
    assert dut.get_observed_state_input_port().get_name() == "observed_state"
    assert dut.get_observed_state_input_port().size() == 4
    assert dut.get_template_posterior_output_port().get_name() == "template_posterior"
    assert dut.get_template_posterior_output_port().size() == len(model.weights_)
    assert dut.get_predicted_rest_output_port().get_name() == "predicted_rest"
    assert dut.get_predicted_rest_output_port().size() == 7 * 4
    assert dut.period == pytest.approx(0.01)
    context = dut.CreateDefaultContext()  # before any update: the prior
    np.testing.assert_allclose(dut.get_template_posterior_output_port().Eval(context), model.weights_)


def test_outputs_follow_the_frames_fed_at_the_recording_rate(model_and_data):
    model, seqs = model_and_data
    x = seqs[5]
    dut = TemplateRecognizerSystem(model, horizon=6, law="lgssm")
    context = _feed(dut, x[:12])
    assert dut.frames_seen(context) == 12
    posterior = dut.get_template_posterior_output_port().Eval(context)
    rec = model.recognizer(law="lgssm")
    for y in x[:12]:
        rec.update(y)
    np.testing.assert_allclose(posterior, rec.template_posterior(), atol=1e-12)
    if not hasattr(model, "template_of_"):  # one component per template: the batch posterior of the 12 frames
        np.testing.assert_allclose(posterior, model.predict_proba([x[:12]])[0], atol=1e-8)
    k = rec.most_likely_template()
    rest = dut.get_predicted_rest_output_port().Eval(context).reshape(6, 4)
    np.testing.assert_allclose(rest, rec.predict_rest(6)[k], atol=1e-12)


def test_the_shape_law_streams_in_the_system_as_in_the_api(model_and_data):
    model, seqs = model_and_data
    x = seqs[3][:15]
    dut = TemplateRecognizerSystem(model, horizon=5)  # the default law: the templates' shape laws
    context = _feed(dut, x)
    rec = model.recognizer(law="shape")
    for y in x:
        rec.update(y)
    posterior = dut.get_template_posterior_output_port().Eval(context)
    np.testing.assert_allclose(posterior, rec.template_posterior(), atol=1e-12)
    np.testing.assert_allclose(posterior, model.recognize_proba([x], ended=False)[0], atol=1e-8)
    rest = dut.get_predicted_rest_output_port().Eval(context).reshape(5, 4)
    np.testing.assert_allclose(rest, rec.predict_rest(5)[rec.most_likely_template()], atol=1e-12)


def test_a_bad_frame_fails_the_update_naming_it(model_and_data):
    model, seqs = model_and_data
    dut = TemplateRecognizerSystem(model)
    frames = seqs[0][:3].copy()
    frames[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"observed_state at t = 0.0100 s: .*non-finite value .* column 1"):
        _feed(dut, frames)
    with pytest.raises(ValueError, match="sample_rate"):
        TemplateRecognizerSystem(model, sample_rate=0.0)
    with pytest.raises(ValueError, match="horizon"):
        TemplateRecognizerSystem(model, horizon=-1)


def test_caption_names_each_change_of_the_recognised_template():
    P = np.array([[0.9, 0.1], [0.6, 0.4], [0.3, 0.7], [0.2, 0.8]])
    caption = recognition_caption(P, sample_rate=10.0, names=["overhand", "swing"])
    assert caption == "recognised: overhand from 0.10 s, swing from 0.30 s (final posterior 0.80)"
    with pytest.raises(ValueError, match="template_posterior"):
        recognition_caption(np.zeros(3))


def test_a_phase_library_streams_in_the_system_as_in_the_api(model_and_data):
    from balero.learn import LEARNERS

    _, seqs = model_and_data
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BayesianLGSSMMixture(n_components=2, hidden_dim=3, max_iter=10, random_state=0,
                                     **{**LEARNERS["phase"], "phase_frames": 12}, velocity_columns=[2, 3]).fit(seqs)
    dut = TemplateRecognizerSystem(model, horizon=4, law="lgssm", durations=[25, 35, 50])
    x = seqs[2][:20]
    context = _feed(dut, x)
    rec = model.recognizer(law="lgssm", durations=[25, 35, 50])
    for y in x:
        rec.update(y)
    np.testing.assert_allclose(dut.get_template_posterior_output_port().Eval(context), rec.template_posterior(),
                               atol=1e-12)
    k = rec.most_likely_template()
    np.testing.assert_allclose(dut.get_predicted_rest_output_port().Eval(context).reshape(4, 4),
                               rec.predict_rest(4)[k], atol=1e-12)


def test_recognize_movement_reads_the_posterior_every_few_frames_and_holds_it(model_and_data):
    model, seqs = model_and_data
    x = seqs[4][:23]
    every_frame = recognize_movement(model, x)
    sparse = recognize_movement(model, x, every=5)
    read = [0, 5, 10, 15, 20, 22]  # and the last frame
    np.testing.assert_allclose(sparse[read], every_frame[read], atol=1e-12)
    np.testing.assert_array_equal(sparse[6:10], np.repeat(sparse[5:6], 4, axis=0))
    np.testing.assert_allclose(every_frame[-1], model.recognize_proba([x], ended=False)[0], atol=1e-8)
    with pytest.raises(ValueError, match="every"):
        recognize_movement(model, x, every=0)
