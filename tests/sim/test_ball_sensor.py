"""BallSensor: latency, frame rate and noise by their statistics; the ideal sensor is a wire."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from balero.sim.ball_sensor import BallSensor, BallSensorConfig

VELOCITY = np.array([1.0, -2.0, 0.5])


def _ramp_state(t):
    """A ball moving at constant VELOCITY from the origin: [p; v] at times t, (len(t), 6)."""
    t = np.atleast_1d(t)
    return np.hstack([np.outer(t, VELOCITY), np.tile(VELOCITY, (len(t), 1))])


def _run(config, duration, seed=0):
    """Simulate the sensor on the ramp; returns (times, observed (N, 6), capture times (N,)) every 1 ms."""
    builder = DiagramBuilder()
    breaks = np.array([0.0, duration + 1.0])
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(breaks, _ramp_state(breaks).T)))
    sensor = builder.AddSystem(BallSensor(config, seed=seed))
    builder.Connect(source.get_output_port(), sensor.get_ball_state_input_port())
    log_state = builder.AddSystem(VectorLogSink(6, 1e-3))
    log_time = builder.AddSystem(VectorLogSink(1, 1e-3))
    builder.Connect(sensor.get_observed_ball_state_output_port(), log_state.get_input_port())
    builder.Connect(sensor.get_capture_time_output_port(), log_time.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    times = log_state.FindLog(context).sample_times()
    return times, log_state.FindLog(context).data().T, log_time.FindLog(context).data()[0]


def test_frames_arrive_at_the_frame_rate_after_the_latency():
    config = BallSensorConfig(position_noise=0.0, velocity_noise=0.0, latency=0.025, frame_rate=100.0)
    times, observed, captured = _run(config, 0.5)
    late = times >= 0.0255
    # the frame shown is the newest captured at least `latency` ago, on the 10 ms frame grid
    expected = np.floor((times[late] - 0.025 + 1e-9) * 100.0) / 100.0
    np.testing.assert_allclose(captured[late], expected, atol=1e-9)
    # and it describes the ball as it was at its capture time, not now
    np.testing.assert_allclose(observed[late], _ramp_state(captured[late]), atol=1e-9)
    assert np.all(np.isnan(captured[times < 0.0245]))  # nothing has arrived yet
    ages = times[late] - captured[late]
    assert ages.min() == pytest.approx(0.025, abs=1e-6) and ages.max() == pytest.approx(0.035, abs=1.5e-3)


def test_noise_has_the_configured_spread_and_no_bias():
    config = BallSensorConfig(position_noise=0.004, velocity_noise=0.05, latency=0.0, frame_rate=200.0)
    times, observed, captured = _run(config, 10.0)
    seen = np.flatnonzero(np.isfinite(captured))
    frames = seen[np.unique(captured[seen], return_index=True)[1]]  # each frame once
    error = observed[frames] - _ramp_state(captured[frames])
    n = len(frames)
    assert n >= 1900
    std = error.std(axis=0)
    # the sample std of n normal draws is within 4 standard errors (sigma / sqrt(2n)) of sigma
    np.testing.assert_allclose(std[:3], 0.004, atol=4 * 0.004 / np.sqrt(2 * n))
    np.testing.assert_allclose(std[3:], 0.05, atol=4 * 0.05 / np.sqrt(2 * n))
    assert np.all(np.abs(error.mean(axis=0)) < 4 * np.repeat([0.004, 0.05], 3) / np.sqrt(n))
    # successive frames' errors are independent
    lag1 = np.corrcoef(error[:-1, 0], error[1:, 0])[0, 1]
    assert abs(lag1) < 4 / np.sqrt(n)


def test_the_seed_sets_the_noise():
    config = BallSensorConfig(latency=0.0, frame_rate=100.0)
    _, a, _ = _run(config, 0.2, seed=1)
    _, b, _ = _run(config, 0.2, seed=1)
    _, c, _ = _run(config, 0.2, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_the_ideal_sensor_is_a_wire():
    times, observed, captured = _run(BallSensorConfig.ideal(), 0.3)
    np.testing.assert_allclose(observed, _ramp_state(times), atol=1e-12)
    np.testing.assert_allclose(captured, times, atol=1e-12)


@pytest.mark.parametrize("changes, message", [
    ({"position_noise": -1.0}, "position_noise"),
    ({"latency": float("nan")}, "latency"),
    ({"frame_rate": 0.0}, "frame_rate"),
    ({"frame_rate": None}, "ideal sensor"),
])
def test_bad_sensor_settings_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        BallSensorConfig(**changes)


def test_bad_seed_is_refused():
    with pytest.raises(ValueError, match="seed"):
        BallSensor(BallSensorConfig(), seed=-1)
