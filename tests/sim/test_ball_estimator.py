"""BallStateEstimator: it follows the ball through the sensor's latency, and it averages the sensor's noise."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from balero.sim import DEFAULT_Q0
from balero.sim.ball_estimator import BallStateEstimator, estimate_noise
from balero.sim.ball_sensor import BallSensor, BallSensorConfig
from balero.sim.config import CUP_WALL
from balero.sim.kinematics import cup_poses

ANCHOR = cup_poses(np.asarray(DEFAULT_Q0))[0] - [0.0, 0.0, CUP_WALL]  # the cup held still at DEFAULT_Q0
G = np.array([0.0, 0.0, -9.81])


def _true_states(times, p0, v0, gravity=G):
    t = np.asarray(times)[:, None]
    return np.hstack([p0 + v0 * t + 0.5 * gravity * t ** 2, v0 + gravity * t])


def _run(p0, v0, sensor, duration, seed=0, gravity=G):
    """Estimates (times, state (N, 6), estimate time (N,)) every 1 ms of a ball flying from (p0, v0)."""
    builder = DiagramBuilder()
    breaks = np.linspace(0.0, duration + 0.1, 400)
    truth = builder.AddSystem(TrajectorySource(PiecewisePolynomial.CubicShapePreserving(
        breaks, _true_states(breaks, p0, v0, gravity).T, zero_end_point_derivatives=False)))
    sensor = builder.AddSystem(BallSensor(sensor, seed=seed))
    estimator = builder.AddSystem(BallStateEstimator(1.0 / sensor.config.frame_rate))
    arm = builder.AddSystem(ConstantVectorSource(np.concatenate([DEFAULT_Q0, np.zeros(7)])))
    builder.Connect(truth.get_output_port(), sensor.get_ball_state_input_port())
    builder.Connect(sensor.get_observed_ball_state_output_port(), estimator.get_observed_ball_state_input_port())
    builder.Connect(sensor.get_capture_time_output_port(), estimator.get_capture_time_input_port())
    builder.Connect(arm.get_output_port(), estimator.get_arm_state_input_port())
    state_log = builder.AddSystem(VectorLogSink(6, 1e-3))
    time_log = builder.AddSystem(VectorLogSink(1, 1e-3))
    builder.Connect(estimator.get_estimated_ball_state_output_port(), state_log.get_input_port())
    builder.Connect(estimator.get_estimate_time_output_port(), time_log.get_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    return (state_log.FindLog(context).sample_times(), state_log.FindLog(context).data().T,
            time_log.FindLog(context).data()[0])


def test_it_follows_a_flying_ball_through_the_latency():
    # thrown up and forward inside the string's reach: a free flight for 0.25 s
    p0, v0 = ANCHOR + [0.0, 0.0, -0.3], np.array([0.3, 0.0, 1.0])
    sensor = BallSensorConfig(position_noise=0.0, velocity_noise=0.0, latency=0.025, frame_rate=100.0)
    times, estimate, at = _run(p0, v0, sensor, 0.25)
    seen = np.isfinite(at)
    assert seen.any() and np.all(times[seen] - at[seen] >= 0.025 - 1e-9)  # an estimate is of the frame's time
    np.testing.assert_allclose(estimate[seen], _true_states(at[seen], p0, v0), atol=2e-4)


def test_it_averages_the_noise_of_the_frames():
    hanging = ANCHOR + [0.0, 0.0, -0.40]  # at rest on the taut string
    sensor = BallSensorConfig(position_noise=0.004, velocity_noise=0.05, latency=0.02, frame_rate=100.0)
    times, estimate, at = _run(hanging, np.zeros(3), sensor, 3.0, seed=3, gravity=np.zeros(3))
    settled = np.isfinite(at) & (times > 0.5)
    frames = np.unique(at[settled], return_index=True)[1]
    error = estimate[settled][frames] - np.concatenate([hanging, np.zeros(3)])
    std = error.std(axis=0)
    # an alpha filter of gain 0.2 keeps sqrt(0.2 / 1.8) = 0.33 of white noise (the string holds the radial part)
    assert np.all(std[:2] < 0.5 * 0.004) and np.all(std[3:5] < 0.6 * 0.05)
    assert std[0] == pytest.approx(estimate_noise(0.004, 0.2), rel=0.4)
    # a small bias along the string: a noisy frame inside the string's reach lets the estimate fall a little
    assert np.all(np.abs(error.mean(axis=0)) < [0.001, 0.001, 0.002, 0.01, 0.01, 0.04])


@pytest.mark.parametrize("kwargs, message", [({"period": 0.0}, "period"), ({"position_gain": 0.0}, "position_gain"),
                                             ({"velocity_gain": 1.5}, "velocity_gain")])
def test_bad_estimator_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BallStateEstimator(**{"period": 0.01, **kwargs})
