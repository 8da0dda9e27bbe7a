"""CatchReplanner: its ports, its output with the input ports fixed (a ball that would be missed changes the
reference, one that would be caught keeps it), a continuous reference across a change, and an episode it saves."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from balero.conditioning import CatchConditionedSampler
from balero.replanning import ReplanConfig, smooth_step
from balero.sim import BaleroConfig, TemplateSource
from balero.sim.kinematics import cup_poses
from balero.sim.replanner import CatchReplanner, PlannedMovement

LEAD_IN = 0.5


@pytest.fixture(scope="module")
def sampler(catch_model):
    return CatchConditionedSampler(catch_model, 0)


@pytest.fixture(scope="module")
def conditioned(sampler):
    """A catch-conditioned movement of the template (a predicted catch from a ball hanging at rest)."""
    found = sampler.sample(np.random.default_rng(1))
    assert found.predicted_catch
    return found


def _hanging_ball(angles):
    """[p; v] of a ball hanging at rest below the cup at these angles (m, m/s)."""
    position, _ = cup_poses(angles)
    return np.concatenate([position + [0.0, 0.0, -0.01 - 0.40], np.zeros(3)])


def _context_with_inputs(replanner, movement, ball_state, capture_time=0.0):
    context = replanner.CreateDefaultContext()
    replanner.SetPlan(context, movement.base, movement.eps, LEAD_IN)
    replanner.get_observed_ball_state_input_port().FixValue(context, ball_state)
    replanner.get_capture_time_input_port().FixValue(context, [capture_time])
    q = replanner.GetPlan(context).state(0.0)[0]
    replanner.get_arm_state_input_port().FixValue(context, np.concatenate([q, np.zeros(7)]))
    return context


def _outputs(replanner, context, times):
    state, acceleration = [], []
    for t in times:
        context.SetTime(t)
        state.append(replanner.get_desired_state_output_port().Eval(context).copy())
        acceleration.append(replanner.get_desired_acceleration_output_port().Eval(context).copy())
    return np.array(state), np.array(acceleration)


def test_replanner_ports_are_named_and_sized(sampler):
    replanner = CatchReplanner(sampler)
    assert [replanner.get_input_port(i).get_name() for i in range(replanner.num_input_ports())] == [
        "observed_ball_state", "capture_time", "arm_state"]
    assert [replanner.get_input_port(i).size() for i in range(3)] == [6, 1, 14]
    assert [replanner.get_output_port(i).get_name() for i in range(replanner.num_output_ports())] == [
        "desired_state", "desired_acceleration"]
    assert [replanner.get_output_port(i).size() for i in range(2)] == [14, 7]


def test_an_unchanged_plan_is_the_template_source_of_the_same_movement(sampler, conditioned):
    replanner = CatchReplanner(sampler, enabled=False)
    context = replanner.CreateDefaultContext()
    replanner.SetPlan(context, conditioned.base, conditioned.eps, LEAD_IN)
    times = LEAD_IN + sampler.times
    source = TemplateSource(samples=(times, conditioned.movement))
    source_context = source.CreateDefaultContext()
    probe = np.concatenate([[0.0, 0.3], np.linspace(LEAD_IN, times[-1], 57), [times[-1] + 0.2]])
    ours = _outputs(replanner, context, probe)
    theirs = _outputs(source, source_context, probe)
    np.testing.assert_allclose(ours[0], theirs[0], atol=1e-8)
    np.testing.assert_allclose(ours[1], theirs[1], atol=1e-6)


def test_a_ball_that_would_be_caught_keeps_the_reference(sampler, conditioned):
    replanner = CatchReplanner(sampler)
    plan = replanner.model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    context = _context_with_inputs(replanner, conditioned, _hanging_ball(plan.angles[0]))
    probe = np.linspace(LEAD_IN, LEAD_IN + sampler.times[-1], 80)
    before = _outputs(replanner, context, probe)[0]
    context.SetTime(0.0)
    Simulator(replanner, context).AdvanceTo(0.05)  # the update at t = 0
    history = replanner.GetPlan(context).history
    assert len(history) == 1 and history[0]["kind"] in ("kept", "confirmed") and history[0]["predicted_catch"]
    np.testing.assert_allclose(_outputs(replanner, context, probe)[0], before, atol=1e-12)


def test_a_ball_that_would_be_missed_changes_the_reference_towards_a_catch(sampler, conditioned):
    replanner = CatchReplanner(sampler)
    plan = replanner.model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    # the ball is seen swinging sideways at 0.4 m/s: the planned movement would miss it
    ball = _hanging_ball(plan.angles[0]) + np.array([0, 0, 0, 0.0, 0.4, 0.0])
    context = _context_with_inputs(replanner, conditioned, ball)
    probe = np.linspace(LEAD_IN, LEAD_IN + sampler.times[-1], 80)
    before = _outputs(replanner, context, probe)[0]
    context.SetTime(0.0)
    Simulator(replanner, context).AdvanceTo(0.35)  # updates at 0, 0.1, 0.2 and 0.3 s, the ball still as seen at 0
    history = replanner.GetPlan(context).history
    assert history[0]["kind"] == "step" and not history[0]["predicted_catch"]
    after = _outputs(replanner, context, probe)[0]
    assert np.abs(after - before)[:, :7].max() > 0.01  # rad: a changed reference
    # Gauss-Newton steps on the same observation bring the predicted catch in
    residuals = [h["residual"] for h in history if h["kind"] == "step"]
    assert history[-1]["predicted_catch"] or residuals[-1] < 0.7 * residuals[0]


def test_a_change_of_the_future_noise_is_the_templates_movement_with_that_noise(sampler, conditioned):
    """With future_noise, a change along the state-noise directions leaves a plan whose angles and spline are those
    of the template's own movement with the changed noise: the recursion written out, smoothed as a TemplateSource
    smooths, and nothing up to the update's frame changes."""
    from balero.sim.template_source import smooth_joint_trajectory

    model = CatchReplanner(sampler, ReplanConfig(future_noise=True)).model
    plan = model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    H, p = sampler.hidden_dim, sampler.params
    t_u, event = LEAD_IN + 0.3, LEAD_IN + 0.3 + 0.4 * sampler.times[-1]
    directions = model._directions(plan, t_u, event)
    M = directions.noise.shape[0]
    assert M >= 1 and directions.angles.shape[0] == H + M
    d = np.concatenate([np.full(H, 0.1), np.linspace(-1.0, 1.0, M)])
    new = model._changed(plan, d, t_u, directions)
    assert new.noise_change.shape == (sampler.n_timesteps, H)
    # the movement the changed plan stands for, written out: the initial state's and the noise's responses
    h, noise_movement = np.zeros(H), []
    for t in range(sampler.n_timesteps):
        if t > 0:
            h = p["A"] @ h + np.sqrt(p["var_H"]) * new.noise_change[t]
        noise_movement.append(p["B"] @ h * p["scale"])
    movement = conditioned.base + np.einsum("h,htv->tv", new.eps, sampler.G) + np.array(noise_movement)
    spline = smooth_joint_trajectory(sampler.times, movement)
    np.testing.assert_allclose(new.angles, spline.vector_values(sampler.times).T, atol=1e-9)
    probe = LEAD_IN + np.linspace(0.0, sampler.times[-1], 41)
    np.testing.assert_allclose(np.array([new.P.value(t)[:, 0] for t in probe]),
                               np.array([spline.value(t - LEAD_IN)[:, 0] for t in probe]), atol=1e-9)
    frame = int(np.floor((t_u - LEAD_IN) * sampler.sample_rate))
    assert np.abs(new.noise_change[:frame + 1]).max() == 0.0
    # the coordinates of the changed plan along the same directions are where the change took them
    np.testing.assert_allclose(model._directions(new, t_u, event).coords[H:], d[H:], atol=1e-9)


def test_future_noise_changes_a_missed_ball_s_reference_along_the_noise_too(sampler, conditioned):
    replanner = CatchReplanner(sampler, ReplanConfig(future_noise=True))
    plan = replanner.model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    ball = _hanging_ball(plan.angles[0]) + np.array([0, 0, 0, 0.0, 0.4, 0.0])
    context = _context_with_inputs(replanner, conditioned, ball)
    context.SetTime(0.0)
    Simulator(replanner, context).AdvanceTo(0.35)
    new = replanner.GetPlan(context)
    steps = [h for h in new.history if h["kind"] == "step"]
    assert steps and all(h["noise_directions"] >= 1 for h in steps)
    assert new.noise_change is not None and np.linalg.norm(new.noise_change) > 1e-3
    assert steps[-1]["noise_change_norm"] == pytest.approx(np.linalg.norm(new.noise_change))
    residuals = [h["residual"] for h in steps]
    assert new.history[-1]["predicted_catch"] or residuals[-1] < 0.7 * residuals[0]


def test_a_change_is_blended_in_without_a_jump(sampler, conditioned):
    replanner = CatchReplanner(sampler, ReplanConfig(blend_time=0.1))
    plan = replanner.model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    t_u = LEAD_IN + 0.2
    d = np.full(sampler.hidden_dim, 0.5)
    new = replanner.model._changed(plan, d, t_u)
    # at the blend's start the new reference is the old one, with the same velocity and acceleration
    for x_old, x_new in zip(plan.reference(t_u), new.reference(t_u)):
        np.testing.assert_allclose(x_new, x_old, atol=1e-9)
    # across the blend's end it is continuous, and afterwards it is the new plan for eps + d
    # (over 2 us the reference's own jerk changes the acceleration by ~0.01 rad/s^2)
    for x_before, x_after, tol in zip(new.reference(t_u + 0.1 - 1e-6), new.reference(t_u + 0.1 + 1e-6),
                                      (1e-4, 1e-3, 2e-2)):
        np.testing.assert_allclose(x_before, x_after, atol=tol)
    later = t_u + 0.3
    np.testing.assert_allclose(new.state(later)[0], new.P.value(later)[:, 0], atol=1e-12)
    assert np.abs(new.state(later)[0] - plan.state(later)[0]).max() > 1e-3
    # before the update the executed part is untouched
    np.testing.assert_allclose(new.state(t_u - 0.05)[0], plan.state(t_u - 0.05)[0], atol=1e-12)


def test_smooth_step_has_flat_ends():
    s, ds, dds = smooth_step(np.array([-0.5, 0.0, 0.5, 1.0, 1.5]))
    np.testing.assert_allclose(s, [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(ds[[0, 1, 3, 4]], 0)
    np.testing.assert_allclose(dds[[0, 1, 3, 4]], 0)


def _rise_then_drop(x_rise, steps=300):
    """A ball relative to the cup (S, 3): up beside the cup at x = ``x_rise`` from 30 cm below to 20 cm above its
    bottom, across to 1 cm off the axis, and down through the rim plane."""
    up = np.stack([np.full(steps, x_rise), np.zeros(steps), np.linspace(-0.3, 0.2, steps)], axis=1)
    across = np.stack([np.linspace(x_rise, 0.01, steps), np.zeros(steps), np.full(steps, 0.2)], axis=1)
    down = np.stack([np.full(steps, 0.01), np.zeros(steps), np.linspace(0.2, 0.0, steps)], axis=1)
    return np.concatenate([up, across, down])


def test_a_flight_through_the_cup_asks_the_ball_to_pass_outside_it(sampler):
    """The forward model's flight ignores the cup, so a crossing aimed at the axis can be one the ball never
    reaches: the ball rising 4.5 cm off the axis meets the cup's wall. The residual's column 3 then asks each path
    to pass the cup's footprint (outer radius + ball radius) plus hit_margin, at the step of the base path's
    contact; a flight that rises clear of the cup has none."""
    from balero.ballistics import SIM_GEOMETRY as g

    model = CatchReplanner(sampler, ReplanConfig(hit_margin=0.01)).model
    rel = np.stack([_rise_then_drop(0.045), _rise_then_drop(0.065)])
    r, k = model._residuals(rel)
    footprint = g.outer_radius + g.ball_radius + 0.01
    np.testing.assert_allclose(r[:, 3], [0.045 - footprint, 0.065 - footprint], atol=1e-12)
    np.testing.assert_allclose(r[:, :2], [[0.01, 0.0], [0.01, 0.0]], atol=1e-3)  # the crossing, 1 cm off the axis
    assert rel[0, k - 1, 2] >= g.depth > rel[0, k, 2]
    clear, _ = model._residuals(np.stack([_rise_then_drop(0.1), _rise_then_drop(0.12)]))
    np.testing.assert_array_equal(clear[:, 3], 0.0)
    # a ball that grazes the rim on its way down is the crossing's to mend, not pushed out of the footprint
    graze = _rise_then_drop(0.2)
    graze[600:, 0] = 0.045  # down 4.5 cm off the axis, through the wall's top
    grazing, _ = model._residuals(np.stack([graze, graze]))
    np.testing.assert_array_equal(grazing[:, 3], 0.0)
    np.testing.assert_allclose(grazing[0, :2], [0.045, 0.0], atol=1e-3)


@pytest.mark.parametrize("field, value", [("period", 0.0), ("blend_time", 0.2), ("max_step", -1.0),
                                          ("velocity_noise", float("nan")),
                                          ("hit_margin", -0.01), ("lead_in_max_step", 0.0),
                                          ("graze_margin", -0.01), ("lead_in_iterations", 0)])
def test_bad_replan_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        ReplanConfig(**{field: value})


def test_a_plan_of_the_wrong_shape_is_refused(sampler, conditioned):
    replanner = CatchReplanner(sampler)
    context = replanner.CreateDefaultContext()
    with pytest.raises(ValueError, match="base_movement"):
        replanner.SetPlan(context, conditioned.base[:-1], conditioned.eps, LEAD_IN)
    with pytest.raises(ValueError, match="eps"):
        replanner.SetPlan(context, conditioned.base, conditioned.eps[:-1], LEAD_IN)
    with pytest.raises(ValueError, match="no plan"):
        replanner.GetPlan(replanner.CreateDefaultContext())


def test_a_movement_past_a_joint_limit_is_repaired_before_it_starts_or_refused(sampler, conditioned, monkeypatch):
    """limit_repair: samples the door would refuse (0.3 rad past the wrist's limit) start as a plan inside the
    limits, whose summary says so and counts the repair among its changes; without it they are refused."""
    from balero.arm import POSITION_UPPER_LIMITS
    from balero.sim.reference_checks import ImplausibleReferenceError

    T = sampler.n_timesteps
    pushed = conditioned.base.copy()
    middle = slice(T // 3, 2 * T // 3)
    pushed[middle, 5] += np.maximum(POSITION_UPPER_LIMITS[5] + 0.3 - conditioned.movement[middle, 5], 0.0)
    with pytest.raises(ImplausibleReferenceError, match="limit"):
        CatchReplanner(sampler, ReplanConfig(limit_repair=False)).SetPlan(
            CatchReplanner(sampler).CreateDefaultContext(), pushed, conditioned.eps, LEAD_IN)
    replanner = CatchReplanner(sampler)
    context = replanner.CreateDefaultContext()
    plan = replanner.SetPlan(context, pushed, conditioned.eps, LEAD_IN)
    assert plan.limit_repair["steps"] >= 1 and plan.limit_repair["eps_change_norm"] > 0.0
    assert plan.angles[:, 5].max() <= POSITION_UPPER_LIMITS[5] + 0.1
    summary = replanner.summary(context)
    assert summary["limit_repair"] == plan.limit_repair and summary["eps_change_norm"] > 0.0
    assert summary["angle_change_rms"] > 0.01  # measured from the movement as given
    # an unchanged movement inside the limits is not touched
    assert replanner.SetPlan(context, conditioned.base, conditioned.eps, LEAD_IN).limit_repair is None
    # one that cannot be brought inside is refused with the door's own message
    def cannot(*args, **kwargs):
        raise ValueError("not inside")

    monkeypatch.setattr(replanner.model.sampler, "within_limits", cannot)
    with pytest.raises(ImplausibleReferenceError, match="wfe .* beyond its upper limit"):
        replanner.SetPlan(context, pushed, conditioned.eps, LEAD_IN)


@pytest.mark.parametrize("push_time, impulse", [(1.0, -0.003), (1.1, -0.006)])
def test_a_pushed_ball_missed_open_loop_is_caught_re_planned(sampler, conditioned, push_time, impulse):
    """The ball is pushed down in flight (N s): the planned movement misses it, the re-planner sees it and
    catches it (the template's variation of its launch and return timing is what it can answer with)."""
    from balero.sim import simulate_episode
    from balero.sim.episode import EpisodeRunner
    from balero.sim.push import BallPushConfig

    config = BaleroConfig(ball_push=BallPushConfig(time=push_time, impulse=(0.0, 0.0, impulse)))
    times = LEAD_IN + sampler.times
    assert simulate_episode((times, conditioned.movement)).caught  # unpushed, the plan catches
    assert not simulate_episode((times, conditioned.movement), config=config).caught
    runner = EpisodeRunner(config, replanner=CatchReplanner(sampler))
    result = runner.run(PlannedMovement(conditioned.base, conditioned.eps, LEAD_IN))
    assert result.caught
    assert result.replan["changes"] >= 1
    # the re-planned movement stays one of the template's: its whitened norm moved by less than one unit
    assert abs(result.replan["eps_norm_final"] - result.replan["eps_norm_initial"]) < 1.0


def _objective(model, plan, ball, sigma):
    """The update's objective of a plan, from its own prediction (no linearisation): |r|^2 / 2 sigma^2 +
    |eps|^2 / 2, r at the plan's own catch event."""
    pred, cup, axis0, residuals, k = model._predict(plan, 0.0, 0.0, plan.end_time + 0.3, True, ball[:3], ball[3:])
    r = residuals[0]
    return float(r @ r) / (2 * sigma ** 2) + 0.5 * float(plan.eps @ plan.eps)


def test_the_line_search_takes_the_step_length_that_lowers_the_objective(sampler, conditioned):
    """The Gauss-Newton step is tried at full, half and quarter length in one batch; the length taken is the one
    of the lowest objective, as each changed plan's own prediction finds (for the step, and for one four times too
    long, where the kinematics linearised at the plan would mislead), and a step that would make the catch worse
    is not taken."""
    model = CatchReplanner(sampler).model
    plan = model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    ball = _hanging_ball(plan.angles[0]) + np.array([0, 0, 0, 0.0, 0.4, 0.0])
    pred, cup, axis0, residuals, k = model._predict(plan, 0.0, 0.0, plan.end_time + 0.3, True, ball[:3], ball[3:])
    sigma = 0.01
    r0 = residuals[0]
    J = (residuals[1:] - r0).T / model.config.fd_step
    d = model._gauss_newton_step(J, r0, plan.eps, sigma, model.config.max_step)
    assert np.linalg.norm(d) > 0.1
    for scale in (1.0, 4.0):  # the step, and one four times too long
        exact = {f: _objective(model, model._changed(plan, f * scale * d, 0.0) if f else plan, ball, sigma)
                 for f in (0.0, *model.LINE_SEARCH_FRACTIONS)}
        chosen = model._line_search(plan, 0.0, 0.0, cup.shape[1], scale * d, r0, sigma, True, ball[:3], ball[3:])
        assert chosen in exact and chosen > 0
        assert exact[chosen] < exact[0.0]
        assert exact[chosen] <= min(exact.values()) + 0.05 * (exact[0.0] - min(exact.values()))
    # the step reversed moves the ball away from the cup: no length of it is taken
    assert model._line_search(plan, 0.0, 0.0, cup.shape[1], -d, r0, sigma, True, ball[:3], ball[3:]) == 0.0


def test_a_ball_coming_in_low_over_the_rim_is_asked_to_pass_higher(sampler):
    """With graze_margin set, a flight that touches the cup's rim on its way down before its crossing gets a
    column 3: its height at the first touching step less the height that clears the rim by the margin."""
    from balero.ballistics import SIM_GEOMETRY as g

    model = CatchReplanner(sampler, ReplanConfig(graze_margin=0.01)).model
    graze = _rise_then_drop(0.2)
    graze[600:, 0] = 0.045  # down 4.5 cm off the axis, through the wall's top
    lifted = graze.copy()
    lifted[:, 2] += 0.002
    r, k = model._residuals(np.stack([graze, lifted]))
    touching = np.flatnonzero((graze[1:k, 2] < g.depth + g.ball_radius) & (graze[1:k, 2] <= graze[:k - 1, 2]))
    j = int(touching[0]) + 1
    np.testing.assert_allclose(r[:, 3], graze[j, 2] + [0.0, 0.002] - (g.depth + g.ball_radius + 0.01), atol=1e-12)
    assert r[0, 3] < 0
    clear, _ = model._residuals(np.stack([_rise_then_drop(0.1), _rise_then_drop(0.12)]))  # down at 1 cm: no graze
    np.testing.assert_array_equal(clear[:, 3], 0.0)


def test_more_steps_while_the_first_posture_is_held_lower_the_objective_further(sampler, conditioned):
    """With lead_in_iterations, an update during the lead-in re-linearises at the plan its step reached and steps
    again: its plan's objective (from its own prediction) is no higher than that of one step, and lower than the
    plan's before."""
    ball = None
    objectives = []
    for iterations in (1, 3):
        model = CatchReplanner(sampler, ReplanConfig(lead_in_iterations=iterations)).model
        plan = model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
        ball = _hanging_ball(plan.angles[0]) + np.array([0, 0, 0, 0.0, 0.4, 0.0])
        new = model.update(plan, 0.0, ball[:3], ball[3:], 0.0)
        assert new.history[-1]["kind"] == "step"
        sigma = new.history[-1]["sigma"]
        objectives.append((_objective(model, plan, ball, sigma), _objective(model, new, ball, sigma)))
        if iterations == 3:
            assert new.history[-1].get("iterations", 1) >= 2
    (before, one), (_, three) = objectives
    assert one < before and three <= one + 1e-9


def test_settings_from_strings():
    import argparse

    from balero.replanning import add_settings_argument, replan_setting

    parser = argparse.ArgumentParser()
    add_settings_argument(parser)
    args = parser.parse_args(["--set", "future_noise=false", "max_step=2", "graze_margin=none", "fd_step=0.05",
                              "lead_in_iterations=3"])
    assert dict(args.set) == {"future_noise": False, "max_step": 2, "graze_margin": None, "fd_step": 0.05,
                              "lead_in_iterations": 3}
    for bad in ("no_such_field=1", "max_step", "max_step="):
        with pytest.raises(argparse.ArgumentTypeError, match="FIELD=VALUE"):
            replan_setting(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="number"):
        replan_setting("max_step=fast")


def test_an_update_runs_with_blas_held_to_one_thread(sampler, conditioned, monkeypatch):
    """The update's products are small; BLAS's threads would only take CPU time from the simulation."""
    import threadpoolctl  # always installed: scikit-learn, a dependency of balero, requires it

    model = CatchReplanner(sampler).model
    seen = []
    original = model._update

    def spy(*args, **kwargs):
        seen.append([info["num_threads"] for info in threadpoolctl.threadpool_info() if info["user_api"] == "blas"])
        return original(*args, **kwargs)

    monkeypatch.setattr(model, "_update", spy)
    plan = model.initial_plan(conditioned.base, conditioned.eps, LEAD_IN)
    model.update(plan, 0.0, *np.split(_hanging_ball(plan.angles[0]), 2), 0.0)
    assert seen and all(n == 1 for n in seen[0])
