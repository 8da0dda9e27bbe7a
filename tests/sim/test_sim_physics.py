"""The physics the Balero world relies on: the string, the cup contact, the scripted catch."""

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

from balero.sim import (
    CUP_INNER_DEPTH,
    CUP_INNER_RADIUS,
    DEFAULT_Q0,
    POSITION_LOWER_LIMITS,
    POSITION_UPPER_LIMITS,
    VELOCITY_LIMITS,
    BaleroConfig,
    MakeBaleroDiagram,
    SetBaleroInitialState,
    TemplateSource,
    scripted_catch,
    simulate_episode,
)
from balero.sim.config import CUP_WALL

L = 0.40
STRING_TOLERANCE = 2e-3
"""How far the taut string may stretch (m): SAP's joint limit is a stiff, not rigid, constraint."""


def hold(q, duration):
    q = np.asarray(q, dtype=float).reshape(7, 1)
    return PiecewisePolynomial.ZeroOrderHold([0.0, duration], np.hstack([q, q]))


def anchor_ball(trajectories):
    """Anchor positions (N, 3) and anchor-to-ball vectors (N, 3) from an episode's records."""
    p_anchor = trajectories.p_cup + trajectories.R_cup @ np.array([0.0, 0.0, -CUP_WALL])
    return p_anchor, trajectories.p_ball - p_anchor


def test_hanging_ball_stays_at_string_length_below_the_anchor():
    result = simulate_episode(hold(DEFAULT_Q0, 1.0), record=True, duration=1.0)
    _, d = anchor_ball(result.trajectories)
    np.testing.assert_allclose(d[-1], [0.0, 0.0, -L], atol=STRING_TOLERANCE)
    assert np.all(np.abs(np.linalg.norm(d, axis=1) - L) < STRING_TOLERANCE)
    assert not result.caught


def violent_reference(duration=2.0, rate=200.0):
    """Shoulder and elbow shaken at 2-3 Hz with large amplitude, the wrist flicked: a hard test for the string."""
    t = np.arange(0.0, duration, 1.0 / rate)
    ramp = np.clip(t / 0.3, 0.0, 1.0)
    q = np.tile(DEFAULT_Q0, (len(t), 1))
    q[:, 0] += ramp * 0.5 * np.sin(2 * np.pi * 2.0 * t)
    q[:, 1] += ramp * 0.3 * np.sin(2 * np.pi * 2.5 * t + 1.0)
    q[:, 3] += ramp * 0.5 * np.sin(2 * np.pi * 3.0 * t + 0.5)
    q[:, 5] += ramp * 0.4 * np.sin(2 * np.pi * 3.0 * t)
    return t, q


def test_string_never_exceeds_its_length_in_a_violent_motion():
    result = simulate_episode(violent_reference(), record=True, duration=2.0)
    _, d = anchor_ball(result.trajectories)
    length = np.linalg.norm(d, axis=1)
    assert length.max() < L + STRING_TOLERANCE
    # The motion must have been violent enough to matter: the string went slack and snapped taut again.
    assert length.min() < L - 0.05
    assert np.mean(length > L - 1e-3) > 0.2


@pytest.fixture(scope="module")
def catch_episode():
    return simulate_episode(scripted_catch(), record=True)


def test_ball_goes_slack_and_flies_on_an_upward_jerk(catch_episode):
    traj = catch_episode.trajectories
    p_anchor, d = anchor_ball(traj)
    length = np.linalg.norm(d, axis=1)
    flight = (traj.times > 0.45) & (traj.times < 0.9)
    # Slack: the ball is well inside the string's reach, and above the anchor (a taut string holds it below).
    assert length[flight].min() < 0.2
    assert np.max(d[flight, 2]) > 0.15
    # Ballistic: while slack and above the cup, the ball falls with g.
    free = flight & (length < L - 0.02) & (d[:, 2] > 0.1)
    z = traj.p_ball[free, 2]
    t = traj.times[free]
    assert len(t) > 50
    acceleration = np.polyfit(t, z, 2)[0] * 2.0
    assert acceleration == pytest.approx(-9.81, abs=0.3)


def test_scripted_motion_catches(catch_episode):
    assert catch_episode.caught
    assert 0.9 < catch_episode.catch_time < 1.6
    assert catch_episode.stop_reason == "caught"
    assert catch_episode.min_ball_cup_distance < 0.02
    traj = catch_episode.trajectories
    p_C = np.einsum("nji,nj->ni", traj.R_cup, traj.p_ball - traj.p_cup)  # ball in the cup frame
    after = traj.times > catch_episode.catch_time - 0.3
    assert np.all(np.hypot(p_C[after, 0], p_C[after, 1]) < CUP_INNER_RADIUS)
    assert np.all((p_C[after, 2] > 0) & (p_C[after, 2] < CUP_INNER_DEPTH))
    # A motion a human arm can make: within the joint, speed and torque limits.
    assert np.all(traj.q >= POSITION_LOWER_LIMITS) and np.all(traj.q <= POSITION_UPPER_LIMITS)
    assert np.all(np.abs(traj.v) < VELOCITY_LIMITS)
    assert not catch_episode.torque_saturated.any()


def test_scripted_motion_catches_without_correction():
    assert simulate_episode(scripted_catch(), correction=False).caught


def test_missing_the_ball_is_no_catch_and_stops_early():
    result = simulate_episode(scripted_catch(dodge=0.0))  # the cup stays under the rising ball and blocks it
    assert not result.caught and np.isnan(result.catch_time)
    assert result.min_ball_cup_distance > 0.03


def test_a_ball_placed_in_the_cup_stays_while_the_arm_holds_still():
    parts = MakeBaleroDiagram(BaleroConfig(), TemplateSource(hold(DEFAULT_Q0, 2.0)), correction=False)
    simulator = parts.CreateSimulator()
    context = simulator.get_mutable_context()
    plant_context = parts.scene.plant.GetMyMutableContextFromRoot(context)
    SetBaleroInitialState(parts.scene, plant_context, DEFAULT_Q0, ball_position_in_cup=[0.0, 0.0, 0.021])
    simulator.Initialize()
    simulator.AdvanceTo(2.0)
    detector_context = parts.detector.GetMyContextFromRoot(context)
    assert parts.detector.caught(detector_context)
    assert parts.detector.catch_time(detector_context) == pytest.approx(0.3, abs=0.011)
    balls = parts.loggers["ball_position"].FindLog(context).data().T
    # It settles on the bottom and does not creep: the last second moves it less than a millimetre.
    last = parts.loggers["ball_position"].FindLog(context).sample_times() > 1.0
    assert np.ptp(balls[last], axis=0).max() < 1e-3
    plant = parts.scene.plant
    X_WC = plant.GetFrameByName("cup").CalcPoseInWorld(plant_context)
    p_C = X_WC.inverse() @ balls[-1]
    assert np.hypot(p_C[0], p_C[1]) < CUP_INNER_RADIUS and 0.0 < p_C[2] < 0.025
