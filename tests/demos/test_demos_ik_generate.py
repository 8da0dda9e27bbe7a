"""Inverse kinematics on balero.sim's control plant, and the presenter's reproducibility."""

import numpy as np
import pytest

from balero import sim
from balero.demos import generate, ik, styles, variability


@pytest.fixture(scope="module")
def solver():
    return ik.CupIK()


def test_default_posture_holds_the_cup_where_balero_sim_says(solver):
    np.testing.assert_allclose(solver.default_cup_position,
                               np.asarray(sim.SHOULDER_POSITION) + sim.CUP_OFFSET_FROM_SHOULDER, atol=1e-4)


def test_start_posture_is_upright_and_near_the_relaxed_one(solver):
    target = solver.default_cup_position + np.array([0.03, -0.02, 0.05])
    q = solver.solve_start(target, solver.q_default)
    p, R = solver.cup_pose(q)
    np.testing.assert_allclose(p, target, atol=2e-4)
    assert R[2, 2] > np.cos(0.011)
    assert np.all(q >= solver.lower - 1e-9) and np.all(q <= solver.upper + 1e-9)
    assert np.linalg.norm(q - solver.q_default) < 0.5


def test_follow_tracks_a_sideways_loop_with_the_cup_upright(solver):
    t = np.arange(0.0, 1.5, ik.IK_STEP)
    u = np.clip(t / 1.2, 0, 1)
    s = u**3 * (10 - 15 * u + 6 * u**2)
    loop = np.stack([0.02 * np.sin(2 * np.pi * s), 0.15 * np.sin(2 * np.pi * s), 0.1 * (1 - np.cos(2 * np.pi * s))], 1)
    path = solver.default_cup_position + loop
    traj = solver.follow(t, path, solver.q_default, solver.q_default)
    assert traj.position_error < 2e-3 and traj.tilt_error < 0.02
    assert traj.feasible()
    np.testing.assert_allclose(traj.times[1] - traj.times[0], 0.005)
    # Forward kinematics of the returned angles reproduces the reported cup path.
    p, _ = solver.cup_pose(traj.q[100])
    np.testing.assert_allclose(p, traj.cup_position[100], atol=1e-9)


def test_motor_noise_is_one_realisation_per_seed():
    p = styles.appendix_a_nominal(0)
    a = variability.motor_noise(p, np.arange(-0.5, 2.0, 1e-3), seed=5)
    b = variability.motor_noise(p, np.arange(0.0, 1.0, 2e-3), seed=5)
    np.testing.assert_allclose(a[500:1500:2], b, atol=1e-12)  # the same noise on any time grid
    assert np.all(a[:500] == 0.0)  # nothing before the movement
    assert np.abs(a).max() > 1e-4  # and something during it


def test_intents_vary_around_the_nominal():
    nominal = styles.appendix_a_nominal(1)
    rng = np.random.default_rng(0)
    intents = [variability.sample_intent(nominal, rng) for _ in range(200)]
    tempo = np.array([i.tempo for i in intents])
    gains = np.array([i.gains for i in intents])
    assert 0.03 < tempo.std() < 0.07 and abs(tempo.mean() - 1) < 0.02
    assert np.all((0.06 < gains.std(axis=0)) & (gains.std(axis=0) < 0.14))
    assert len({i.noise_seed for i in intents}) == 200


def test_a_trial_slot_is_reproducible():
    nominals, _ = styles.load_nominals()
    config = generate.GeneratorConfig(max_attempts=2)
    seed = np.random.SeedSequence(11)
    first, counts1 = generate.perform_trial(0, nominals[0], seed, config)
    second, counts2 = generate.perform_trial(0, nominals[0], np.random.SeedSequence(11), config)
    assert counts1.intents == counts2.intents and counts1.accepted == counts2.accepted
    assert counts1.intents >= 1 and counts1.forward_rollouts > 0
    if first is not None:
        np.testing.assert_array_equal(first.commanded[1], second.commanded[1])
        np.testing.assert_array_equal(first.recording.sequence, second.recording.sequence)
