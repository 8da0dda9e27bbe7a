"""Catch-conditioned sampling: the linear parametrisation is exactly the template's recursion, the search finds a
catch the Drake world confirms, and bad input is refused."""

import numpy as np
import pytest

from balero.conditioning import CatchConditionedSampler, ConditioningConfig, sample_catching


def _brute_force(params, T, z, noise):
    """The paper's recursion written out: h_1 = m_1 + sqrt(var_1) z, h_t = A h_{t-1} + mu_t + noise_t, v = B h."""
    h = params["m1"] + np.sqrt(params["var_1"]) * z
    out = []
    for t in range(T):
        if t > 0:
            h = params["A"] @ h + (params["mu"][t] if t < len(params["mu"]) else 0.0) + noise[t]
        out.append(params["B"] @ h)
    return np.array(out) * params["scale"] + params["mean"]


def test_movement_is_linear_in_the_whitened_initial_state(catch_model):
    sampler = CatchConditionedSampler(catch_model, 0)
    p = sampler.params
    rng = np.random.default_rng(3)
    X0 = sampler._base(np.random.default_rng(5))
    noise = np.sqrt(p["var_H"]) * np.random.default_rng(5).standard_normal((sampler.n_timesteps, sampler.hidden_dim))
    z = rng.standard_normal(sampler.hidden_dim)
    np.testing.assert_allclose(X0 + np.einsum("h,htv->tv", z, sampler.G),
                               _brute_force(p, sampler.n_timesteps, z, noise), rtol=1e-9, atol=1e-9)
    # ... and so is the smoothing spline the template source fits to it.
    Q = sampler._smoothed_angles(X0) + np.tensordot(z, sampler.QG, axes=1)
    np.testing.assert_allclose(Q, sampler._smoothed_angles(X0 + np.einsum("h,htv->tv", z, sampler.G)), atol=1e-9)


def test_generative_parameters_reproduce_the_models_mean_movement(catch_model):
    p = catch_model.generative_parameters(0)
    T = int(catch_model.n_timesteps_[0])
    mean, _ = catch_model.sample(1, component=0, noise=False)
    np.testing.assert_allclose(_brute_force(p, T, np.zeros(p["m1"].size), np.zeros((T, p["m1"].size))), mean[0],
                               atol=1e-10)
    with pytest.raises(ValueError, match="component"):
        catch_model.generative_parameters(1)


def test_a_phase_template_is_conditioned_in_time_through_its_linear_time_map():
    """With time_base="phase" the rollout runs over the phase frames and is played back over n_timesteps_ frames;
    the movement stays linear in the whitened initial state, and its mean is the model's own noise-free sample."""
    from balero.learn import LEARNERS, BayesianLGSSMMixture
    from balero.sim import scripted_catch

    sequences = []
    for speed, back in [(3.7, 0.68), (3.8, 0.70), (3.9, 0.71), (3.8, 0.69)]:
        t, q = scripted_catch(launch_speed=speed, return_time=back)
        sequences.append(np.hstack([q, np.gradient(q, t, axis=0)]))
    model = BayesianLGSSMMixture(n_components=1, hidden_dim=6, max_iter=20, random_state=0, phase_frames=60,
                                 **LEARNERS["phase"]).fit(sequences)
    sampler = CatchConditionedSampler(model, 0)
    p = sampler.params
    T = int(model.n_timesteps_[0])
    assert p["time_map"].shape == (T, 60) and sampler.G.shape[1] == T
    mean, _ = model.sample(1, component=0, noise=False)
    z = np.random.default_rng(0).standard_normal(sampler.hidden_dim)
    phase_rollout = _brute_force(p, 60, z, np.zeros((60, sampler.hidden_dim)))
    expected = p["time_map"] @ (phase_rollout - p["mean"]) + p["mean"]
    np.testing.assert_allclose(mean[0] + np.einsum("h,htv->tv", z, sampler.G), expected, rtol=1e-9, atol=1e-9)
    # the state-noise directions a re-planner changes are the phase recursion's too
    _check_noise_directions(sampler, 5, T // 2)


def _check_noise_directions(sampler, after, target):
    """The directions against the recursion written out: each is whitened noise after ``after`` only, they are
    orthonormal, the movement each adds is the recursion's with that noise, and no other noise after ``after``
    of the same size moves the target frame's angles as far along the same line (least norm)."""
    p = sampler.params
    noise, X = sampler.noise_directions(after, target)
    M = noise.shape[0]
    assert M >= 1 and noise.shape[1:] == (sampler._steps, sampler.hidden_dim)
    np.testing.assert_allclose(noise.reshape(M, -1) @ noise.reshape(M, -1).T, np.eye(M), atol=1e-9)
    zero = np.zeros(sampler.hidden_dim)
    played = (lambda x: x) if p["time_map"] is None else (lambda x: p["time_map"] @ (x - p["mean"]) + p["mean"])
    drawn = np.random.default_rng(1).standard_normal((sampler._steps, sampler.hidden_dim)) * np.sqrt(p["var_H"])
    for j in range(M):
        changed = drawn + np.sqrt(p["var_H"]) * noise[j]
        expected = played(_brute_force(p, sampler._steps, zero, changed)) - played(_brute_force(p, sampler._steps,
                                                                                                 zero, drawn))
        np.testing.assert_allclose(X[j], expected, atol=1e-9)
    fixed = np.arange(sampler.n_timesteps) <= after
    assert np.abs(X[:, fixed]).max() < 1e-12
    # least norm: a random whitened noise change after `after`, scaled to unit norm, moves the target angles less
    # along its own direction than the directions' combination that moves them the same way
    rng = np.random.default_rng(7)
    basis = X[:, target, :7].T                                                # (7, M)
    for _ in range(5):
        z = rng.standard_normal(noise.shape[1:])
        z[:int(np.flatnonzero(np.abs(noise).sum(axis=(0, 2)))[0])] = 0.0
        z /= np.linalg.norm(z)
        moved = played(_brute_force(p, sampler._steps, zero, drawn + np.sqrt(p["var_H"]) * z))[target, :7] \
            - played(_brute_force(p, sampler._steps, zero, drawn))[target, :7]
        c, *_ = np.linalg.lstsq(basis, moved, rcond=None)
        np.testing.assert_allclose(basis @ c, moved, atol=1e-9)    # the directions span what the noise reaches
        assert np.linalg.norm(c) <= 1.0 + 1e-9


def test_noise_directions_are_the_least_noise_that_moves_the_target_frame(catch_model):
    sampler = CatchConditionedSampler(catch_model, 0)
    _check_noise_directions(sampler, 10, sampler.n_timesteps // 2)
    _check_noise_directions(sampler, 0, sampler.n_timesteps - 1)
    with pytest.raises(ValueError, match="after_frame"):
        sampler.noise_directions(20, 20)


def test_a_movement_past_a_joint_limit_is_brought_inside_by_its_own_noise_and_initial_state(catch_model):
    """within_limits: a movement pushed past a joint limit comes back inside every limit, the change is the
    template's own (the recursion with the returned noise change and initial state), and a movement inside the
    limits is returned as it is."""
    from balero.arm import POSITION_LOWER_LIMITS, POSITION_UPPER_LIMITS

    sampler = CatchConditionedSampler(catch_model, 0)
    p = sampler.params
    found = sampler.sample(np.random.default_rng(1))
    same = sampler.within_limits(found.base, found.eps)
    assert same[3] == 0 and same[2] is None and np.array_equal(same[0], found.base)
    # push the wrist flexion 0.2 rad past its upper limit over the middle third of the movement
    T = sampler.n_timesteps
    q = found.movement[:, 5]
    bump = np.zeros(T)
    bump[T // 3:2 * T // 3] = np.maximum(POSITION_UPPER_LIMITS[5] + 0.2 - q[T // 3:2 * T // 3], 0.0)
    pushed = found.base.copy()
    pushed[:, 5] += np.convolve(bump, np.ones(9) / 9, mode="same")
    base, eps, noise_change, steps = sampler.within_limits(pushed, found.eps)
    assert steps >= 1 and noise_change is not None
    movement = base + np.einsum("h,htv->tv", eps, sampler.G)
    assert np.all(movement[:, :7] >= POSITION_LOWER_LIMITS - 1e-12)
    assert np.all(movement[:, :7] <= POSITION_UPPER_LIMITS + 1e-12)
    # the noise change's movement, written out
    zero = np.zeros(sampler.hidden_dim)
    expected = _brute_force(p, T, zero, np.sqrt(p["var_H"]) * noise_change) - _brute_force(p, T, zero, 0 * noise_change)
    np.testing.assert_allclose(base - pushed, expected, atol=1e-9)


def test_search_finds_a_catch_that_the_drake_world_confirms(catch_model):
    from balero.sim import simulate_episode

    (m,) = sample_catching(catch_model, 0, 1, random_state=0)
    assert m.predicted_catch and np.isfinite(m.predicted_entry_time) and m.predicted_miss_distance == 0.0
    assert m.rollouts > 0 and 1 <= m.attempts <= len(ConditioningConfig().noise_scales)
    times = 0.5 + np.arange(len(m.movement)) / 200.0
    assert simulate_episode((times, m.movement), correction=False).caught


def test_without_the_search_this_templates_draws_miss(catch_model):
    """What makes the previous test mean something: the draws the search starts from do not catch."""
    sampler = CatchConditionedSampler(catch_model, 0)
    caught = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        X0 = sampler._base(rng)
        ((_, c, _),) = sampler._evaluate([(sampler._smoothed_angles(X0), rng.standard_normal(sampler.hidden_dim)[None])])
        caught.append(bool(c[0]))
    assert sum(caught) <= 1


def test_the_same_seed_gives_the_same_movement(catch_model):
    config = ConditioningConfig(max_generations=3, noise_scales=(1.0,), popsize=8)
    a = sample_catching(catch_model, 0, 2, random_state=7, config=config)
    b = sample_catching(catch_model, 0, 2, random_state=7, config=config)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.movement, y.movement)
    assert not np.array_equal(a[0].movement, a[1].movement)


def test_searches_side_by_side_equal_searches_alone(catch_model):
    """sample_many shares the forward model's runs between searches; each must still get exactly its own result,
    including searches that stop after different numbers of generations and attempts."""
    config = ConditioningConfig(max_generations=4, noise_scales=(1.0, 0.5), popsize=8)
    sampler = CatchConditionedSampler(catch_model, 0, config=config)
    seeds = [3, 11, 12]
    together = sampler.sample_many(seeds)
    alone = [sampler.sample(s) for s in seeds]
    assert len({m.rollouts for m in alone}) > 1  # the searches did not all run the same course
    for a, b in zip(together, alone):
        np.testing.assert_array_equal(a.movement, b.movement)
        assert (a.rollouts, a.attempts, a.predicted_catch) == (b.rollouts, b.attempts, b.predicted_catch)


def test_a_batch_scores_each_path_as_alone(catch_model):
    sampler = CatchConditionedSampler(catch_model, 0)
    rng = np.random.default_rng(5)
    batches = [(sampler._smoothed_angles(sampler._base(rng)), rng.standard_normal((n, sampler.hidden_dim)))
               for n in (3, 5)]
    together = sampler._evaluate(batches)
    for batch, (cost, caught, pred) in zip(batches, together):
        ((cost1, caught1, pred1),) = sampler._evaluate([batch])
        np.testing.assert_array_equal(cost, cost1)
        np.testing.assert_array_equal(caught, caught1)
        np.testing.assert_array_equal(pred.entry_time, pred1.entry_time)


@pytest.mark.parametrize("field, value", [("popsize", 0), ("max_generations", 0), ("noise_scales", ()),
                                          ("noise_scales", (1.0, 2.0)),
                                          ("sigma0", 0.0), ("prior_weight", -1.0), ("prediction_step", 0.0),
                                          ("centring", 0.0), ("component_draws", 0)])
def test_bad_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        ConditioningConfig(**{field: value})


def test_bad_requests_are_refused(catch_model):
    with pytest.raises(ValueError, match="n_samples"):
        sample_catching(catch_model, 0, 0)
    with pytest.raises(ValueError, match="component"):
        CatchConditionedSampler(catch_model, 3)
    with pytest.raises(ValueError, match="sample_rate"):
        CatchConditionedSampler(catch_model, 0, sample_rate=0.0)


def test_a_zero_noise_scale_draws_the_noise_free_mean(catch_model):
    sampler = CatchConditionedSampler(catch_model, 0)
    mean, _ = catch_model.sample(1, component=0, noise=False)
    np.testing.assert_allclose(sampler._base(np.random.default_rng(0), 0.0), mean[0], atol=1e-10)
    (m,) = sample_catching(catch_model, 0, 1, random_state=0,
                           config=ConditioningConfig(noise_scales=(0.0,), max_generations=2, popsize=8))
    assert m.noise_scale == 0.0 and m.attempts == 1


def test_an_entry_into_a_tilted_cup_is_no_catch_and_has_no_miss_distance(catch_model):
    """The forward model assumes an upright cup: an entry with the cup tilted beyond max_tilt is no catch, and
    its miss distance is NaN, not the forward model's 0 (nothing measures that miss). Here every candidate enters
    a cup tilted too far, so the search must report exactly that."""
    import dataclasses

    config = ConditioningConfig(max_generations=2, noise_scales=(1.0,), popsize=8)
    sampler = CatchConditionedSampler(catch_model, 0, config=config)
    scored = sampler._evaluate

    def all_tilted(batches):
        out = []
        for cost, _, pred in scored(batches):
            entered = dataclasses.replace(pred, caught=np.ones_like(pred.caught), min_distance=0.0 * cost)
            out.append((cost, np.zeros_like(pred.caught), entered))
        return out

    sampler._evaluate = all_tilted
    m = sampler.sample(0)
    assert not m.predicted_catch and np.isnan(m.predicted_miss_distance)


def test_a_template_of_two_components_searches_each_and_plays_them_at_its_length():
    from balero.conditioning import TemplateCatchSampler
    from balero.learn import BayesianLGSSMMixture
    from balero.sim import scripted_catch

    sequences = []
    for i, (speed, back) in enumerate([(3.7, 0.60), (3.8, 0.62), (3.75, 0.61), (3.9, 0.74), (3.85, 0.76),
                                       (3.95, 0.75)]):
        t, q = scripted_catch(launch_speed=speed, return_time=back)
        x = np.hstack([q, np.gradient(q, t, axis=0)])
        sequences.append(x if i < 3 else x[:-25])  # the second component's recordings end earlier
    model = BayesianLGSSMMixture(n_components=2, hidden_dim=6, max_iter=20, random_state=0,
                                 init_params=np.array([0, 0, 0, 1, 1, 1]), n_templates=1).fit(sequences)
    assert model.n_components_ == 2 and model.n_templates_ == 1
    assert model.n_timesteps_[0] != model.n_timesteps_[1]  # the two components' own lengths differ
    config = ConditioningConfig(max_generations=2, noise_scales=(1.0,), popsize=6, component_draws=1)
    sampler = TemplateCatchSampler(model, 0, config=config)
    seeds = list(range(8))
    found = sampler.sample_many(seeds)
    assert {m.movement.shape for m in found} == {(int(model.template_n_timesteps_[0]), 14)}
    picks = [int(np.random.default_rng(s).choice(2, p=sampler.probabilities)) for s in seeds]
    assert set(picks) == {0, 1}  # both components searched
    # each movement is its component's search on the template's length, drawing on from the same generator
    alone = []
    for p, s in zip(picks, seeds):
        rng = np.random.default_rng(s)
        rng.choice(2, p=sampler.probabilities)
        alone.append(CatchConditionedSampler(model, int(sampler.components[p]), config=config,
                                             n_timesteps=sampler.n_timesteps).sample_many([rng])[0])
    for a, b in zip(found, alone):
        np.testing.assert_array_equal(a.movement, b.movement)

    # Conditioning on the catch conditions the component too: after a search that predicts no catch the
    # component is drawn again from the same generator, up to component_draws in all, and the nearest miss is
    # kept when none catches. The oracle replays that one movement at a time.
    redraw = ConditioningConfig(max_generations=2, noise_scales=(1.0,), popsize=6, component_draws=3)
    sampler = TemplateCatchSampler(model, 0, config=redraw)
    found = sampler.sample_many(seeds)
    alone = {c: CatchConditionedSampler(model, int(c), config=redraw, n_timesteps=sampler.n_timesteps)
             for c in sampler.components}
    for s, movement in zip(seeds, found):
        rng, tried = np.random.default_rng(s), []
        while len(tried) < 3 and not (tried and tried[-1][1].predicted_catch):
            c = int(sampler.components[rng.choice(2, p=sampler.probabilities)])
            tried.append((c, alone[c].sample_many([rng])[0]))
        c, expected = tried[-1] if tried[-1][1].predicted_catch else min(
            tried, key=lambda pair: pair[1].predicted_miss_distance)
        assert movement.component == c and movement.component_draws == len(tried)
        np.testing.assert_array_equal(movement.movement, expected.movement)
        assert movement.attempts == sum(m.attempts for _, m in tried)
    assert any(m.component_draws > 1 for m in found)  # this weak search fails often enough to redraw
