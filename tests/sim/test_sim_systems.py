"""The LeafSystems and the template source, dut style: fixed named inputs, evaluated named outputs."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from balero.sim import (
    CUP_FRAME_NAME,
    DEFAULT_Q0,
    CatchDetector,
    JacobianTransposeCorrection,
    MakeControlPlant,
    TemplateSource,
    smooth_joint_trajectory,
)
from balero.sim.catch_detector import ball_inside_cup
from balero.sim.config import BALL_RADIUS, CUP_INNER_DEPTH, CUP_INNER_RADIUS
from balero.sim.correction import gap_to_opening
from sim_helpers import RATE, StandInTemplateModel, smooth_motion


def eval_source(source, t):
    context = source.CreateDefaultContext()
    context.SetTime(t)
    state = source.GetOutputPort("desired_state").Eval(context)
    return state[:7], state[7:], source.GetOutputPort("desired_acceleration").Eval(context)


def test_template_source_is_a_leaf_system_with_two_named_ports():
    t = np.arange(100) / RATE
    source = TemplateSource(samples=(t, smooth_motion(t)[0]))
    assert isinstance(source, LeafSystem) and source.get_name() == "template_source"
    assert source.num_input_ports() == 0 and source.num_output_ports() == 2
    assert source.GetOutputPort("desired_state").size() == 14
    assert source.GetOutputPort("desired_acceleration").size() == 7
    assert source.get_desired_state_output_port().get_name() == "desired_state"
    assert source.get_desired_acceleration_output_port().get_name() == "desired_acceleration"
    # No state: everything a calc reads is the time and the reference parameter.
    context = source.CreateDefaultContext()
    assert context.num_total_states() == 0 and context.num_abstract_parameters() == 1


@pytest.mark.parametrize("columns", [7, 14])
def test_template_source_velocity_and_acceleration_are_derivatives(columns):
    t = np.arange(300) / RATE
    q, v = smooth_motion(t)
    source = TemplateSource(samples=(t, np.hstack([q, v])[:, :columns]))
    h = 1e-5
    for time in (0.1, 0.53, 1.2):
        q_m, v_m, _ = eval_source(source, time - h)
        q_p, v_p, _ = eval_source(source, time + h)
        _, v_0, a_0 = eval_source(source, time)
        np.testing.assert_allclose((q_p - q_m) / (2 * h), v_0, atol=1e-6)
        np.testing.assert_allclose((v_p - v_m) / (2 * h), a_0, atol=1e-4 * max(1.0, np.abs(a_0).max()))


def test_template_source_holds_the_final_posture():
    t = np.arange(100) / RATE
    source = TemplateSource(samples=(t, smooth_motion(t)[0]))
    q_end, _, _ = eval_source(source, source.end_time)
    q, v, a = eval_source(source, source.end_time + 0.7)
    np.testing.assert_array_equal(q, q_end)
    np.testing.assert_array_equal(v, np.zeros(7))
    np.testing.assert_array_equal(a, np.zeros(7))


def test_template_source_holds_the_first_posture_before_a_late_start():
    t = 0.5 + np.arange(100) / RATE  # starts at 0.5 s
    source = TemplateSource(samples=(t, smooth_motion(t)[0]))
    assert source.start_time == pytest.approx(0.5)
    q_start, v_start, _ = eval_source(source, 0.5)
    assert np.abs(v_start).max() > 0.1  # the reference is moving at its start ...
    for time in (0.0, 0.3, 0.4999):
        q, v, a = eval_source(source, time)  # ... but before it, it holds still
        np.testing.assert_array_equal(q, q_start)
        np.testing.assert_array_equal(v, np.zeros(7))
        np.testing.assert_array_equal(a, np.zeros(7))


def test_template_source_matches_the_trajectory_and_its_derivatives():
    t = np.arange(200) / RATE
    trajectory = smooth_joint_trajectory(t, smooth_motion(t)[0])
    source = TemplateSource(trajectory)
    assert source.GetTrajectory(source.CreateDefaultContext()) is source.trajectory
    trajectory_at_construction = trajectory.Clone()
    trajectory.shiftRight(0.25)  # the source keeps its own copy
    assert source.trajectory.isApprox(trajectory_at_construction, 0.0)
    trajectory = trajectory_at_construction
    for time in (0.0, 0.013, 0.5, 0.77, trajectory.end_time()):
        q, v, a = eval_source(source, time)
        np.testing.assert_allclose(q, trajectory.value(time)[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, trajectory.EvalDerivative(time, 1)[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(a, trajectory.EvalDerivative(time, 2)[:, 0], rtol=0, atol=1e-6)


def test_template_source_agrees_with_drakes_trajectory_source_including_the_holds():
    t = 0.2 + np.arange(150) / RATE
    trajectory = smooth_joint_trajectory(t, smooth_motion(t)[0])
    source = TemplateSource(trajectory)
    drake = TrajectorySource(trajectory, output_derivative_order=2, zero_derivatives_beyond_limits=True)
    drake_context = drake.CreateDefaultContext()
    for time in (0.0, 0.1999, 0.2, 0.37, 0.6, trajectory.end_time(), trajectory.end_time() + 1e-9, 5.0):
        drake_context.SetTime(time)
        expected = drake.get_output_port().Eval(drake_context)  # [q; v; a]
        q, v, a = eval_source(source, time)
        np.testing.assert_allclose(np.concatenate([q, v, a]), expected, rtol=0, atol=1e-9)


def other_trajectory():
    t = np.arange(150) / RATE
    q, _ = smooth_motion(t + 0.4)
    return smooth_joint_trajectory(t, q[:, ::-1] * 0.5)


def test_setting_the_trajectory_in_a_context_changes_that_context_only():
    t = np.arange(200) / RATE
    first, second = smooth_joint_trajectory(t, smooth_motion(t)[0]), other_trajectory()
    source = TemplateSource(first)
    context, untouched = source.CreateDefaultContext(), source.CreateDefaultContext()
    state = source.get_desired_state_output_port()
    context.SetTime(0.3)
    untouched.SetTime(0.3)
    before = state.Eval(context).copy()  # cached at this time ...
    source.SetTrajectory(context, second)
    after = state.Eval(context)  # ... and the swap invalidates it: the parameter is a prerequisite
    np.testing.assert_allclose(after[:7], second.value(0.3)[:, 0], rtol=0, atol=1e-12)
    assert not np.allclose(after, before)
    np.testing.assert_array_equal(state.Eval(untouched), before)
    assert source.GetTrajectory(context).isApprox(second, 0.0) and source.trajectory.isApprox(first, 0.0)
    np.testing.assert_array_equal(state.Eval(context.Clone()), after)  # a clone replays what its context holds
    source.SetDefaultContext(context)
    np.testing.assert_array_equal(state.Eval(context), before)  # a reset context gets the default back
    with pytest.raises(ValueError, match="7x1"):
        source.SetTrajectory(context, PiecewisePolynomial.ZeroOrderHold([0.0, 1.0], np.zeros((6, 2))))
    with pytest.raises(ValueError, match="Trajectory"):
        source.SetTrajectory(context, np.zeros((7, 10)))


def test_update_trajectory_changes_the_default_not_live_contexts():
    t = np.arange(200) / RATE
    first, second = smooth_joint_trajectory(t, smooth_motion(t)[0]), other_trajectory()
    source = TemplateSource(samples=(t, smooth_motion(t)[0]))
    live = source.CreateDefaultContext()
    source.UpdateTrajectory(second)
    assert source.trajectory.isApprox(second, 0.0) and source.samples is None
    assert source.end_time == pytest.approx(second.end_time())
    assert source.GetTrajectory(source.CreateDefaultContext()) is source.trajectory
    assert source.GetTrajectory(live).isApprox(first, 0.0)
    source.SetDefaultContext(live)
    assert source.GetTrajectory(live) is source.trajectory


def test_template_source_outputs_are_cached_per_time():
    calls = []

    class CountingSource(TemplateSource):
        def _calc_desired_state(self, context, output):
            calls.append(context.get_time())
            super()._calc_desired_state(context, output)

    t = np.arange(100) / RATE
    source = CountingSource(samples=(t, smooth_motion(t)[0]))
    context = source.CreateDefaultContext()
    port = source.get_desired_state_output_port()
    for time in (0.1, 0.2):
        context.SetTime(time)
        for _ in range(3):
            port.Eval(context)
    assert calls == [0.1, 0.2]


def test_template_source_rejects_another_systems_context():
    t = np.arange(100) / RATE
    source = TemplateSource(samples=(t, smooth_motion(t)[0]))
    other = TemplateSource(samples=(t, smooth_motion(t)[0]))
    with pytest.raises(ValueError, match="not a context of this TemplateSource"):
        source.GetTrajectory(other.CreateDefaultContext())


def test_smoothing_removes_sensor_noise_and_fuses_velocities():
    rng = np.random.default_rng(0)
    t = np.arange(400) / RATE
    q, v = smooth_motion(t)
    noisy_q = q + rng.normal(0, 0.005, q.shape)
    noisy_v = v + rng.normal(0, 0.05, v.shape)
    inner = (t > 0.1) & (t < t[-1] - 0.1)
    rms = {}
    for X in (noisy_q, np.hstack([noisy_q, noisy_v])):
        fit = smooth_joint_trajectory(t, X)
        q_fit = np.stack([fit.value(s).ravel() for s in t[inner]])
        v_fit = np.stack([fit.derivative(1).value(s).ravel() for s in t[inner]])
        rms[X.shape[1]] = (np.sqrt(np.mean((q_fit - q[inner]) ** 2)), np.sqrt(np.mean((v_fit - v[inner]) ** 2)))
    # Angles only: better than the raw 5 mrad samples, and a velocity (never measured) within 0.25 rad/s.
    assert rms[7][0] < 0.0025 and rms[7][1] < 0.25
    # Fusing the 0.05 rad/s velocity estimates: the velocity error drops below theirs, the angle error too.
    assert rms[14][0] < 0.6 * rms[7][0] and rms[14][1] < 0.05


@pytest.mark.parametrize("n_samples", [600, 31, 8])
def test_the_smoothing_operator_is_the_smoothing_spline(n_samples):
    """smoothing_operator's matrices reproduce smooth_joint_trajectory's values at the sample times and its end
    slopes, for long samples (fitted) and short ones (interpolated)."""
    from balero.sim.template_source import SmoothingOperator

    times = np.arange(n_samples) / 200.0
    X = np.cumsum(np.random.default_rng(n_samples).standard_normal((3, n_samples, 14)), axis=1) * 0.01
    smoothing = SmoothingOperator(times)
    angles, slopes = smoothing(X[..., :7], X[..., 7:])
    assert angles.shape == (3, n_samples, 7) and slopes.shape == (3, 2, 7)
    for x, a, s in zip(X, angles, slopes):
        trajectory = smooth_joint_trajectory(times, x)
        velocity = trajectory.MakeDerivative(1)
        expected = trajectory.vector_values(times).T
        np.testing.assert_allclose(a, expected, atol=1e-12)
        np.testing.assert_allclose(smoothing.Kq @ x[:, :7] + smoothing.Kv @ x[:, 7:], expected, atol=1e-12)
        np.testing.assert_allclose(s, np.stack([velocity.value(times[0])[:, 0], velocity.value(times[-1])[:, 0]]),
                                   atol=1e-10)


def test_template_source_draws_one_seeded_sample_at_construction():
    model = StandInTemplateModel()
    a = TemplateSource(template=(model, 2), random_state=3)
    assert model.calls == 1
    for time in np.linspace(0, 2, 20):
        eval_source(a, time)
    assert model.calls == 1  # calcs draw nothing
    b = TemplateSource(template=(model, 2), random_state=3)
    c = TemplateSource(template=(model, 2), random_state=4)
    np.testing.assert_array_equal(eval_source(a, 0.8)[0], eval_source(b, 0.8)[0])
    assert not np.allclose(eval_source(a, 0.8)[0], eval_source(c, 0.8)[0])
    assert a.samples[1].shape == (300, 14)


def test_template_source_rejects_bad_input():
    t = np.arange(50) / RATE
    with pytest.raises(ValueError, match=r"\(T, 7\) or \(T, 14\)"):
        TemplateSource(samples=(t, np.zeros((50, 12))))
    with pytest.raises(ValueError, match="50 entries"):
        TemplateSource(samples=(t, np.zeros((40, 7))))
    with pytest.raises(ValueError, match="increasing"):
        TemplateSource(samples=(t[::-1], np.zeros((50, 7))))
    with pytest.raises(ValueError, match="exactly one"):
        TemplateSource()
    with pytest.raises(ValueError, match="sample"):
        TemplateSource(template=(object(), 0))
    with pytest.raises(ValueError, match="7x1"):
        TemplateSource(PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.zeros((3, 2))))
    with pytest.raises(ValueError, match="Trajectory"):
        TemplateSource(np.zeros((7, 50)))


@pytest.fixture(scope="module")
def control_plant():
    return MakeControlPlant()


def correction_output(dut, q, p_ball):
    context = dut.CreateDefaultContext()
    dut.GetInputPort("plant_state").FixValue(context, np.concatenate([q, np.zeros(7)]))
    dut.GetInputPort("ball_position").FixValue(context, p_ball)
    return dut.GetOutputPort("generalized_force").Eval(context)


def test_correction_ports(control_plant):
    dut = JacobianTransposeCorrection(control_plant)
    assert dut.GetInputPort("plant_state").size() == 14
    assert dut.GetInputPort("ball_position").size() == 3
    assert dut.GetOutputPort("generalized_force").size() == 7


def test_gap_to_opening_geometry():
    r, depth = CUP_INNER_RADIUS, CUP_INNER_DEPTH
    assert gap_to_opening(np.array([0.0, 0.0, depth + 0.05])) == pytest.approx(0.05 - BALL_RADIUS)
    assert gap_to_opening(np.array([0.01, -0.02, depth])) == pytest.approx(-BALL_RADIUS)  # in the opening
    assert gap_to_opening(np.array([r + 0.03, 0.0, depth])) == pytest.approx(0.03 - BALL_RADIUS)  # beside the rim
    assert gap_to_opening(np.array([0.0, 0.0, BALL_RADIUS])) == pytest.approx(depth - 2 * BALL_RADIUS)  # resting


def test_correction_is_exactly_zero_unless_the_ball_is_near_the_opening(control_plant):
    dut = JacobianTransposeCorrection(control_plant, gain=100.0, radius=0.03)
    q = np.array(DEFAULT_Q0)
    X_WC = cup_pose(control_plant, q)
    above = lambda h: X_WC @ np.array([0.0, 0.0, CUP_INNER_DEPTH + BALL_RADIUS + h])  # noqa: E731
    beside = lambda h: X_WC @ np.array([CUP_INNER_RADIUS + BALL_RADIUS + h, 0.0, CUP_INNER_DEPTH])  # noqa: E731
    for p_ball in (above(0.0301), above(0.2), beside(0.0301), X_WC @ np.array([0.0, 0.0, BALL_RADIUS])):
        np.testing.assert_array_equal(correction_output(dut, q, p_ball), np.zeros(7))
    for p_ball in (above(0.0299), beside(0.0299), above(-0.03)):
        assert np.abs(correction_output(dut, q, p_ball)).max() > 0.01


def test_correction_is_the_mass_matrix_times_the_jacobian_transpose_direction(control_plant):
    gain = 80.0
    dut = JacobianTransposeCorrection(control_plant, gain=gain, radius=0.03)
    rng = np.random.default_rng(1)
    q = np.array(DEFAULT_Q0) + rng.normal(0, 0.1, 7)
    p_T = dut.target_position(q)
    error = np.array([0.01, -0.015, 0.012])
    tau = correction_output(dut, q, p_T + error)
    h = 1e-6
    J_fd = np.stack([(dut.target_position(q + h * e) - dut.target_position(q - h * e)) / (2 * h)
                     for e in np.eye(7)], axis=1)  # (3, 7)
    context = control_plant.CreateDefaultContext()
    control_plant.SetPositions(context, q)
    M = control_plant.CalcMassMatrix(context)
    np.testing.assert_allclose(tau, M @ (J_fd.T @ (gain * error)), rtol=1e-6, atol=1e-9)
    # The joint acceleration it adds, M^-1 tau, moves the target point towards the ball (first order).
    qdd = np.linalg.solve(M, tau)
    assert (J_fd @ qdd) @ error > 0


def test_correction_rejects_bad_parameters(control_plant):
    with pytest.raises(ValueError, match="gain"):
        JacobianTransposeCorrection(control_plant, gain=-1.0)
    with pytest.raises(ValueError, match="radius"):
        JacobianTransposeCorrection(control_plant, radius=0.0)


def test_ball_inside_cup_geometry():
    assert ball_inside_cup(np.array([0.0, 0.0, 0.02]))
    assert ball_inside_cup(np.array([0.039, 0.0, 0.07]))
    assert not ball_inside_cup(np.array([0.041, 0.0, 0.02]))  # outside the wall
    assert not ball_inside_cup(np.array([0.0, 0.0, 0.08]))  # above the rim
    assert not ball_inside_cup(np.array([0.0, 0.0, -0.01]))  # below the bottom


def cup_pose(control_plant, q):
    context = control_plant.CreateDefaultContext()
    control_plant.SetPositions(context, q)
    return control_plant.GetFrameByName(CUP_FRAME_NAME).CalcPoseInWorld(context)


def cup_point(control_plant, q, p_C):
    context = control_plant.CreateDefaultContext()
    control_plant.SetPositions(context, q)
    return control_plant.GetFrameByName(CUP_FRAME_NAME).CalcPoseInWorld(context) @ np.asarray(p_C, dtype=float)


def test_catch_detector_ports_and_latching(control_plant):
    dut = CatchDetector(control_plant, hold_time=0.3, period=0.01)
    assert dut.GetInputPort("plant_state").size() == 14 and dut.GetInputPort("ball_position").size() == 3
    q = np.array(DEFAULT_Q0)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.GetInputPort("plant_state").FixValue(context, np.concatenate([q, np.zeros(7)]))
    ball = dut.GetInputPort("ball_position")
    inside, outside = cup_point(control_plant, q, [0, 0, 0.02]), cup_point(control_plant, q, [0, 0, 0.12])
    # Inside for 0.2 s only (a ball flying through): no catch.
    ball.FixValue(context, inside)
    simulator.AdvanceTo(0.2)
    ball.FixValue(context, outside)
    simulator.AdvanceTo(0.5)
    assert dut.GetOutputPort("caught").Eval(context)[0] == 0.0
    assert np.isnan(dut.GetOutputPort("catch_time").Eval(context)[0])
    # Back inside from the check at t = 0.5 (events at an AdvanceTo boundary run at the start of the next
    # advance, so they see the new input): caught 0.3 s later, at 0.8, and latched when the ball leaves.
    ball.FixValue(context, inside)
    simulator.AdvanceTo(1.0)
    assert dut.GetOutputPort("caught").Eval(context)[0] == 1.0
    assert dut.GetOutputPort("catch_time").Eval(context)[0] == pytest.approx(0.80, abs=1e-9)
    ball.FixValue(context, outside)
    simulator.AdvanceTo(1.5)
    assert dut.caught(context) and dut.catch_time(context) == pytest.approx(0.80, abs=1e-9)


def test_catch_detector_ignores_a_ball_on_the_rim(control_plant):
    dut = CatchDetector(control_plant)
    q = np.array(DEFAULT_Q0)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.GetInputPort("plant_state").FixValue(context, np.concatenate([q, np.zeros(7)]))
    dut.GetInputPort("ball_position").FixValue(context, cup_point(control_plant, q, [0.045, 0, 0.095]))
    simulator.AdvanceTo(1.0)
    assert not dut.caught(context)
