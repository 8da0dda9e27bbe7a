"""The presenter's forward model: physics it relies on, and its catch test."""

import numpy as np

from balero import ballistics as fm

G = fm.CupBallGeometry()
DT = 1e-3


def test_hanging_ball_stays_at_rest():
    cup = np.zeros((1, 1000, 3))
    pred = fm.predict(cup, DT)
    assert not pred.caught[0] and not pred.hit_outside[0]
    assert np.isnan(pred.release_time[0])  # the string never went slack


def test_string_is_one_sided_and_never_stretches():
    t = np.arange(0, 1.5, DT)
    cup = np.stack([0.2 * np.sin(2 * np.pi * 2.5 * t), 0.1 * np.sin(2 * np.pi * 3.1 * t),
                    0.15 * np.sin(2 * np.pi * 1.7 * t)], axis=1)
    pred = fm.predict(cup[None], DT, fm.CupBallGeometry(outer_radius=0.0, inner_radius=0.0), trace=True)
    anchor = cup + np.array([0, 0, -G.anchor_below_bottom])
    length = np.linalg.norm(pred.ball_path[0] - anchor, axis=1)
    assert length.max() <= G.string_length + 1e-9
    assert length.min() < G.string_length - 0.05  # it went slack: the string does not push like a rod


def _launch_dodge_return(returns: bool) -> np.ndarray:
    """Cup path: a 0.3 m upward jerk in 0.15 s (the ball flies), a 12 cm dodge sideways, and back under it."""
    t = np.arange(0, 1.4, DT)

    def ramp(t0, duration):
        u = np.clip((t - t0) / duration, 0, 1)
        return u**3 * (10 - 15 * u + 6 * u**2)

    cup = np.zeros((t.size, 3))
    cup[:, 2] = 0.3 * ramp(0.1, 0.15)
    cup[:, 1] = 0.12 * ramp(0.24, 0.08) - (0.12 * ramp(0.5, 0.12) if returns else 0.0)
    return cup


def test_ball_falling_into_the_cup_is_caught_and_beside_it_is_not():
    cup = np.stack([_launch_dodge_return(True), _launch_dodge_return(False)])
    pred = fm.predict(cup, DT, trace=True)
    assert np.isfinite(pred.release_time).all()
    assert pred.caught[0] and not pred.hit_outside[0]
    assert pred.entry_offset[0] < pred.clearance
    assert not pred.caught[1]
    assert pred.cost()[0] < 0 < pred.cost()[1]
    # The ball really came from above: at entry it is above the rim and moving down relative to the cup.
    i = int(round(pred.entry_time[0] / DT))
    rel = pred.ball_path[0] - cup[0]
    assert rel[i - 1, 2] >= G.depth > rel[i, 2]


def test_a_vertical_launch_under_a_still_cup_is_a_hit_not_a_catch():
    cup = _launch_dodge_return(True)
    cup[:, 1] = 0.0  # no dodge: the rising ball meets the cup's bottom from below
    pred = fm.predict(cup[None], DT)
    assert pred.hit_outside[0] and not pred.caught[0]


def test_batch_equals_single():
    rng = np.random.default_rng(0)
    t = np.arange(0, 1.0, DT)
    cups = np.stack([np.stack([a * np.sin(3 * t), b * np.sin(5 * t), c * t ** 2], 1)
                     for a, b, c in rng.uniform(0.05, 0.3, (4, 3))])
    batch = fm.predict(cups, DT)
    for i in range(4):
        one = fm.predict(cups[i:i + 1], DT)
        np.testing.assert_allclose(one.min_distance, batch.min_distance[i:i + 1])
        assert one.caught[0] == batch.caught[i]


def _varied_paths(n_per_trial=6, n_trials=12, seed=0):
    """Cup paths of shipped demonstrations at 1 kHz (catches), and copies shifted, scaled and retimed (misses,
    hits, near catches): a mix of every outcome the forward model tells apart."""
    from balero import demos

    data = demos.load_default()
    rng = np.random.default_rng(seed)
    paths = []
    for i in rng.choice(len(data.cup_paths), n_trials, replace=False):
        cup = np.asarray(data.cup_paths[i], float)
        t = np.arange(len(cup)) / data.sample_rate
        fine = np.arange(0.0, t[-1], DT)
        base = np.stack([np.interp(fine, t, cup[:, j]) for j in range(3)], axis=1)
        paths.append(base)
        for _ in range(n_per_trial - 1):
            warp = np.clip(fine * rng.uniform(0.97, 1.03), 0, fine[-1])
            x = np.stack([np.interp(warp, fine, base[:, j]) for j in range(3)], axis=1)
            x = base[0] + (x - base[0]) * rng.uniform(0.95, 1.05, 3) + rng.normal(0, 0.01, 3) * np.minimum(fine, 1)[:, None]
            paths.append(x)
    n = min(len(p) for p in paths)
    return np.stack([p[:n] for p in paths])


def test_vectorised_flight_reproduces_the_step_by_step_model():
    """The forward model steps only the dynamics and reads catches and contacts off the whole flight afterwards;
    its first implementation decided them step by step (tests/demos/forward_model_reference.py). Nominals, the
    shipped data and the study's movements were computed with that one, so the numbers must be the same."""
    from forward_model_reference import reference_predict

    paths = _varied_paths()
    new = fm.predict(paths, DT, trace=True)
    old = reference_predict(paths, DT, trace=True)
    assert 0 < new.caught.sum() < len(paths) and new.hit_outside.any()  # the mix covers every outcome
    # The compiled flight sums its dot products in the order NumPy's einsum does on x86-64, and is identical to
    # the last bit here; a machine whose einsum sums in another order may differ by an ulp, hence 1e-12 m.
    for name in ("caught", "hit_outside"):
        np.testing.assert_array_equal(getattr(new, name), getattr(old, name), err_msg=name)
    for name in ("entry_time", "entry_offset", "min_distance", "crossing_offset", "hit_depth", "ball_path"):
        np.testing.assert_allclose(getattr(new, name), getattr(old, name), rtol=0, atol=1e-12, err_msg=name)
    # release: the same while the ball flies; after a catch the old loop went on counting slack steps
    flying = ~old.caught | (old.release_time < old.entry_time)
    np.testing.assert_allclose(new.release_time[flying], old.release_time[flying], rtol=0, atol=1e-12)
    assert np.all(np.isnan(new.release_time[~flying]))
