"""The forward model started from a ball state read off the Drake world follows that world's ball."""

import numpy as np
import pytest

from balero import ballistics
from balero.sim import BaleroConfig, MakeBaleroDiagram, SetBaleroInitialState, scripted_catch
from balero.sim.kinematics import cup_poses


@pytest.fixture(scope="module")
def scripted():
    return scripted_catch()


@pytest.mark.parametrize("t1, flying", [(0.3, False), (0.36, False), (0.45, True), (0.6, True)])
def test_prediction_from_the_worlds_ball_state_follows_the_world(scripted, t1, flying):
    """Hanging before the throw, thrown on a taut string, and in free flight (the scripted catch enters the cup at
    about 0.95 s; over 0.25 s the model and the world part by a few millimetres)."""
    times, q = scripted
    parts = MakeBaleroDiagram(BaleroConfig(), (times, q), log=True)
    simulator = parts.CreateSimulator()
    context = simulator.get_mutable_context()
    plant = parts.scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    SetBaleroInitialState(parts.scene, plant_context, q[0])
    simulator.Initialize()
    simulator.AdvanceTo(t1)
    ball = plant.GetBodyByName("ball")
    position = plant.EvalBodyPoseInWorld(plant_context, ball).translation().copy()
    velocity = plant.EvalBodySpatialVelocityInWorld(plant_context, ball).translational().copy()
    q_now = plant.GetPositions(plant_context, parts.scene.arm).copy()
    for logger in parts.loggers.values():
        logger.FindMutableLog(context).Clear()
    simulator.AdvanceTo(t1 + 0.25)
    arm = parts.loggers["arm_state"].FindLog(context).data().T
    world_ball = parts.loggers["ball_position"].FindLog(context).data().T        # every 1 ms after t1
    cup = cup_poses(np.vstack([q_now, arm[:, :7]]))[0]
    predicted = ballistics.predict(cup[None], 1e-3, ball_start=(position, velocity), trace=True).ball_path[0, 1:]
    error = np.linalg.norm(predicted - world_ball, axis=1)
    assert error.max() < 0.008  # m, over 0.25 s (measured: 1-6 mm)
    # a flying ball started at rest instead would be far off: the observed velocity is what the model uses
    if flying:
        at_rest = ballistics.predict(cup[None], 1e-3, ball_start=(position, np.zeros(3)), trace=True).ball_path[0, 1:]
        assert np.linalg.norm(at_rest - world_ball, axis=1).max() > 0.05


def test_a_ball_start_hanging_at_rest_is_the_default_start():
    t = np.arange(0.0, 0.8, 1e-3)
    cup = np.stack([0.2 * np.sin(2 * np.pi * t), np.zeros_like(t), 1.0 + 0.1 * np.sin(3 * np.pi * t)], axis=1)[None]
    hanging = cup[0, 0] + np.array([0.0, 0.0, -0.01 - 0.40])
    default = ballistics.predict(cup, 1e-3, trace=True)
    given = ballistics.predict(cup, 1e-3, trace=True, ball_start=(hanging, np.zeros(3)))
    np.testing.assert_allclose(given.ball_path, default.ball_path, atol=1e-12)


def test_a_flight_continued_from_its_last_state_is_the_whole_flight():
    """The re-planner continues a prediction from its last sample and ``final_velocity``: split in two, the
    flight must be the same as in one piece (up to the cup's velocity at the split, a one-sided difference)."""
    t = np.arange(0.0, 1.4, 1e-3)
    u = np.clip((t - 0.1) / 0.15, 0, 1)
    lift = 0.3 * u ** 3 * (10 - 15 * u + 6 * u ** 2)  # a jerk up: the string goes slack, the ball flies
    cup = np.stack([0.05 * np.sin(4 * t), 0.1 * np.sin(3 * t), lift], axis=1)[None] + np.zeros((5, 1, 3))
    cup[:, :, 0] += np.linspace(0.0, 0.02, 5)[:, None]
    whole = ballistics.predict(cup, 1e-3, trace=True)
    assert whole.final_velocity.shape == (5, 3)
    split = 700
    first = ballistics.predict(cup[:, :split + 1], 1e-3, trace=True)
    rest = ballistics.predict(cup[:, split:], 1e-3, trace=True,
                              ball_start=(first.ball_path[:, -1], first.final_velocity))
    joined = np.concatenate([first.ball_path, rest.ball_path[:, 1:]], axis=1)
    assert not whole.caught.any()  # a caught ball is frozen in the trace, which would hide the flight
    np.testing.assert_allclose(joined, whole.ball_path, atol=1e-4)
    np.testing.assert_allclose(rest.final_velocity, whole.final_velocity, atol=1e-3)
    # and a wrong velocity at the split would not pass: the continuation depends on it
    wrong = ballistics.predict(cup[:, split:], 1e-3, trace=True,
                               ball_start=(first.ball_path[:, -1], first.final_velocity + 0.1))
    assert np.abs(wrong.ball_path[:, -1] - whole.ball_path[:, -1]).max() > 1e-2


@pytest.mark.parametrize("ball_start, message", [((np.zeros(3),), "pair"), ((np.zeros(2), np.zeros(3)), "shape"),
                                                 ((np.zeros(3), np.full(3, np.nan)), "finite")])
def test_a_bad_ball_start_is_refused(ball_start, message):
    with pytest.raises(ValueError, match=message):
        ballistics.predict(np.zeros((1, 10, 3)), 1e-3, ball_start=ball_start)
