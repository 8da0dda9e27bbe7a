"""The controller: tracking, torque saturation, the diagram's wiring, and the episode record."""

import numpy as np
import pytest
from pydrake.trajectories import PiecewisePolynomial

from sim_helpers import StandInTemplateModel

from balero.sim import (
    DEFAULT_Q0,
    TORQUE_LIMITS,
    BaleroConfig,
    MakeBaleroDiagram,
    SetBaleroInitialState,
    TemplateSource,
    scripted_catch,
    simulate_episode,
)


def minimum_jerk_move(delta, duration, rate=200.0, rest=0.2):
    """From DEFAULT_Q0 to DEFAULT_Q0 + delta (rad) in ``duration`` s after ``rest`` s: (times, q (T, 7))."""
    t = np.arange(0.0, rest + duration + rest, 1.0 / rate)
    s = np.clip((t - rest) / duration, 0.0, 1.0)
    return t, np.asarray(DEFAULT_Q0) + np.outer(s ** 3 * (10 - 15 * s + 6 * s * s), delta)


def test_tracking_error_on_a_smooth_reference_stays_small():
    delta = np.array([0.4, 0.3, -0.3, 0.4, 0.5, -0.3, 0.2])
    result = simulate_episode(minimum_jerk_move(delta, 1.0), duration=1.6)
    assert result.max_tracking_error < 0.01  # rad; the ball's unmodelled swing is the main disturbance
    assert result.tracking_error.shape == (7,)
    assert not result.torque_saturated.any()


def test_torque_is_saturated_at_the_limits_and_reported():
    # A 1.2 rad shoulder and elbow step in 60 ms asks for far more than a human shoulder can give.
    times, q = minimum_jerk_move(np.array([1.2, 0, 0, 1.0, 0, 0, 0]), 0.06, rest=0.05)
    parts = MakeBaleroDiagram(BaleroConfig(), TemplateSource(PiecewisePolynomial.FirstOrderHold(times, q.T)),
                              correction=False)
    simulator = parts.CreateSimulator()
    context = simulator.get_mutable_context()
    plant = parts.scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    SetBaleroInitialState(parts.scene, plant_context, DEFAULT_Q0)
    simulator.Initialize()
    saturation = parts.diagram.GetSubsystemByName("torque_saturation")
    exceeded = False
    for t in np.arange(0.05, 0.2, 0.005):
        simulator.AdvanceTo(t)
        commanded = parts.controller.get_output_port_control().Eval(parts.controller.GetMyContextFromRoot(context))
        applied = saturation.get_output_port().Eval(saturation.GetMyContextFromRoot(context))
        np.testing.assert_allclose(applied, np.clip(commanded, -TORQUE_LIMITS, TORQUE_LIMITS))
        exceeded |= bool(np.any(np.abs(commanded) > TORQUE_LIMITS))
    assert exceeded
    result = simulate_episode((times, q), correction=False, duration=0.3)
    assert result.torque_saturated[0] and result.max_torque[0] > TORQUE_LIMITS[0]
    assert result.saturation_time[0] > 0.0


def test_diagram_names_its_subsystems():
    parts = MakeBaleroDiagram()
    names = {system.get_name() for system in parts.diagram.GetSystems()}
    expected = {"plant", "scene_graph", "template_source", "controller", "correction", "torque_adder",
                "torque_saturation", "ball_position", "catch_detector", "log_arm_state", "log_ball_position"}
    assert expected <= names


def test_episode_record_is_complete_and_consistent():
    result = simulate_episode(scripted_catch(), record=True)
    traj = result.trajectories
    n = len(traj.times)
    assert traj.q.shape == traj.v.shape == traj.q_desired.shape == (n, 7)
    assert traj.p_cup.shape == traj.p_ball.shape == (n, 3) and traj.R_cup.shape == (n, 3, 3)
    assert traj.times[-1] == pytest.approx(result.duration)
    assert result.max_tracking_error == pytest.approx(np.abs(traj.q_desired - traj.q).max())
    np.testing.assert_allclose(result.max_torque, np.abs(traj.commanded_torque).max(axis=0))
    assert result.correction_active_time > 0.0 and result.correction_peak_torque > 0.0
    # A "minor correction": it shifts the cup by a few centimetres at most, against the same episode without it.
    plain = simulate_episode(scripted_catch(), record=True, correction=False).trajectories
    n = min(len(plain.times), n)
    shift = np.linalg.norm(traj.p_cup[:n] - plain.p_cup[:n], axis=1).max()
    assert 0.002 < shift < 0.04
    assert result.correction_active_time < 0.5
    assert result.realtime_factor > 0 and result.cpu_time > 0


def test_early_stops_do_not_change_the_outcome():
    config = BaleroConfig()
    for reference in (scripted_catch(), scripted_catch(dodge=0.0), scripted_catch(return_time=0.58)):
        quick = simulate_episode(reference, config=config)
        full = simulate_episode(reference, config=config.replace(stop_after_catch=None),
                                duration=reference[0][-1] + config.settle_time)
        assert quick.caught == full.caught
        if quick.caught:
            assert quick.catch_time == full.catch_time
    assert simulate_episode(scripted_catch(dodge=0.0)).stop_reason == "ball_below"


def test_the_template_source_runs_once_per_step_in_the_whole_diagram():
    calls = []

    class CountingSource(TemplateSource):
        def _calc_desired_state(self, context, output):
            calls.append(context.get_time())
            super()._calc_desired_state(context, output)

        def _calc_desired_acceleration(self, context, output):
            calls.append(-1.0 - context.get_time())
            super()._calc_desired_acceleration(context, output)

    times, q = scripted_catch()
    parts = MakeBaleroDiagram(BaleroConfig(), CountingSource(samples=(times, q)))
    simulator = parts.CreateSimulator()
    SetBaleroInitialState(parts.scene, parts.scene.plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
                          q[0])
    simulator.Initialize()
    simulator.AdvanceTo(0.05)
    # Read by the controller, its logger and (through the controller) the correction and the plant, yet each output
    # is computed once per time: it depends on time and the reference only.
    assert len(calls) == len(set(calls))
    assert 2 * 50 <= len(calls) <= 2 * 51


def test_the_diagram_takes_a_source_system_of_ones_own():
    from pydrake.systems.framework import LeafSystem

    class HoldStill(LeafSystem):
        def __init__(self):
            super().__init__()
            x = np.concatenate([DEFAULT_Q0, np.zeros(7)])
            self._state = self.DeclareVectorOutputPort("desired_state", 14, lambda c, o: o.SetFromVector(x),
                                                       prerequisites_of_calc={self.nothing_ticket()})
            self._acceleration = self.DeclareVectorOutputPort("desired_acceleration", 7, lambda c, o: o.SetZero(),
                                                              prerequisites_of_calc={self.nothing_ticket()})
            self.set_name("template_source")

        def get_desired_state_output_port(self):
            return self._state

        def get_desired_acceleration_output_port(self):
            return self._acceleration

    source = HoldStill()
    parts = MakeBaleroDiagram(BaleroConfig(), source, log=False)
    assert parts.source is source
    controller_context = parts.controller.GetMyContextFromRoot(parts.diagram.CreateDefaultContext())
    np.testing.assert_array_equal(parts.controller.get_input_port_desired_state().Eval(controller_context)[:7],
                                  DEFAULT_Q0)
    with pytest.raises(ValueError, match="template must be"):
        MakeBaleroDiagram(BaleroConfig(), "scripted catch")


def test_a_reused_diagram_runs_each_reference_as_a_fresh_one_would():
    from balero.sim import EpisodeRunner

    config = BaleroConfig()
    reused = EpisodeRunner(config)
    reused.run(scripted_catch(dodge=0.0), record=True)  # leaves another reference behind in its context
    again = reused.run(scripted_catch(), record=True)
    fresh = EpisodeRunner(config).run(scripted_catch(), record=True)
    np.testing.assert_array_equal(again.trajectories.q_desired, fresh.trajectories.q_desired)
    np.testing.assert_array_equal(again.trajectories.p_ball, fresh.trajectories.p_ball)
    assert again.caught and again.catch_time == fresh.catch_time
    # The source's default stays the runner's placeholder: each reference lived in the context only.
    assert reused.parts.source.end_time == 1.0


def test_same_reference_same_result():
    a = simulate_episode(scripted_catch())
    b = simulate_episode(scripted_catch())
    assert a.catch_time == b.catch_time and a.min_ball_cup_distance == b.min_ball_cup_distance


def test_simulate_episode_accepts_angles_and_velocities_and_rejects_bad_references():
    times, q = scripted_catch()
    v = np.gradient(q, times, axis=0)
    assert simulate_episode((times, np.hstack([q, v]))).caught
    with pytest.raises(ValueError, match=r"\(T, 7\) or \(T, 14\)"):
        simulate_episode((times, q[:, :5]))
    with pytest.raises(ValueError, match="reference must be"):
        simulate_episode("catch")


def test_lowest_point_of_the_cup_inside_matches_brute_force():
    from balero.sim import CUP_INNER_DEPTH, CUP_INNER_RADIUS, EpisodeRunner

    runner = EpisodeRunner(BaleroConfig())
    plant, context = runner.parts.scene.plant, runner._plant_context
    rng = np.random.default_rng(2)
    phi = np.linspace(0, 2 * np.pi, 2000)
    rim = np.stack([CUP_INNER_RADIUS * np.cos(phi), CUP_INNER_RADIUS * np.sin(phi), np.zeros_like(phi)], axis=1)
    for _ in range(5):
        q = np.asarray(DEFAULT_Q0) + rng.normal(0, 1.0, 7)  # includes tilted and upside-down cups
        plant.SetPositions(context, runner.parts.scene.arm, q)
        X_WC = plant.GetFrameByName("cup").CalcPoseInWorld(context)
        points = np.vstack([rim, rim + [0, 0, CUP_INNER_DEPTH]])  # the lowest point is on a boundary circle
        brute = min((X_WC @ p)[2] for p in points)
        assert runner._lowest_cup_inside() == pytest.approx(brute, abs=1e-5)


def test_records_of_earlier_episodes_survive_later_ones():
    first = simulate_episode(scripted_catch(), record=True)
    kept = first.trajectories.p_ball.copy()
    simulate_episode(scripted_catch(dodge=0.0), record=True)
    np.testing.assert_array_equal(first.trajectories.p_ball, kept)


def test_a_learned_template_reference_is_sampled_with_the_seed():
    model = StandInTemplateModel(n_timesteps=200)
    a = simulate_episode((model, 1), seed=5, record=True, duration=1.0)
    b = simulate_episode((model, 1), seed=5, record=True, duration=1.0)
    c = simulate_episode((model, 1), seed=6, record=True, duration=1.0)
    np.testing.assert_array_equal(a.trajectories.q_desired, b.trajectories.q_desired)
    assert not np.allclose(a.trajectories.q_desired, c.trajectories.q_desired)
    assert a.max_tracking_error < 0.05


def test_plot_episode_draws_four_panels_and_refuses_unrecorded_episodes():
    import matplotlib

    matplotlib.use("Agg")
    from balero.sim.plots import plot_episode

    result = simulate_episode(scripted_catch(), record=True)
    fig = plot_episode(result)
    assert len(fig.axes) == 4 and "caught" in fig._suptitle.get_text()
    with pytest.raises(ValueError, match="record=True"):
        plot_episode(simulate_episode(scripted_catch()))
