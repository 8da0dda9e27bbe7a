"""Perturbations of an episode: a controller whose arm model is wrong, a push on the ball."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from balero.sim import BaleroConfig, MakeBaleroDiagram, MakeControlPlant, SetBaleroInitialState
from balero.sim.config import BALL_MASS
from balero.sim.push import BallPush, BallPushConfig


def _mass_matrix(config):
    plant = MakeControlPlant(config)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(config.q0))
    return plant.CalcTotalMass(context), plant.CalcMassMatrix(context)


def test_a_wrong_arm_model_scales_every_link():
    exact_mass, exact_M = _mass_matrix(BaleroConfig())
    wrong_mass, wrong_M = _mass_matrix(BaleroConfig(control_mass_scale=1.05))
    lumped = BALL_MASS + BaleroConfig().string_mass  # the hanging ball's lumped mass is not the arm's
    assert wrong_mass - lumped == pytest.approx(1.05 * (exact_mass - lumped), rel=1e-9)
    # the lumped ball's share of M is small; the arm's share is 5 % larger
    assert np.all(np.diag(wrong_M) > 1.04 * np.diag(exact_M))
    assert np.all(np.diag(wrong_M) < 1.051 * np.diag(exact_M))


def test_the_world_keeps_the_true_arm():
    parts = MakeBaleroDiagram(BaleroConfig(control_mass_scale=1.1), catch_detector=False, log=False)
    plant, control = parts.scene.plant, parts.control_plant

    def arm_mass(p, instance):
        return sum(p.get_body(i).default_mass() for i in p.GetBodyIndices(instance)
                   if p.get_body(i).name() != "lumped_ball")

    true_mass = arm_mass(plant, parts.scene.arm)
    assert arm_mass(control, control.GetModelInstanceByName("arm")) == pytest.approx(1.1 * true_mass, rel=1e-9)
    assert true_mass == pytest.approx(arm_mass(MakeControlPlant(BaleroConfig()),
                                               MakeControlPlant(BaleroConfig()).GetModelInstanceByName("arm")))


def test_the_push_acts_only_during_its_window():
    parts = MakeBaleroDiagram(BaleroConfig(), log=False, catch_detector=False)
    ball = parts.scene.plant.GetBodyByName("ball")
    push = BallPush(ball, BallPushConfig(time=0.2, impulse=(0.0, 0.01, 0.0), duration=0.01))
    context = push.CreateDefaultContext()
    for t, on in ((0.19, False), (0.2, True), (0.205, True), (0.2101, False)):
        context.SetTime(t)
        forces = push.get_output_port().Eval(context)
        assert len(forces) == int(on)
        if on:
            np.testing.assert_allclose(forces[0].F_Bq_W.translational(), [0.0, 1.0, 0.0])


def test_a_push_on_the_hanging_ball_gives_it_the_impulse():
    impulse = np.array([0.0, 0.005, 0.0])  # N s, sideways: across the hanging string
    config = BaleroConfig(ball_push=BallPushConfig(time=0.1, impulse=tuple(impulse)))
    parts = MakeBaleroDiagram(config, log=False, catch_detector=False)
    simulator = Simulator(parts.diagram)
    plant = parts.scene.plant
    plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    SetBaleroInitialState(parts.scene, plant_context, np.asarray(config.q0))
    simulator.AdvanceTo(0.125)
    v = plant.EvalBodySpatialVelocityInWorld(plant_context, plant.GetBodyByName("ball")).translational()
    # the ball and the string's bead move together: dv = J / (m_ball + m_bead)
    expected = impulse / (BALL_MASS + config.string_mass)
    np.testing.assert_allclose(v, expected, atol=0.1 * np.linalg.norm(expected))


@pytest.mark.parametrize("changes, message", [({"impulse": (1.0, 2.0)}, "impulse"), ({"time": -1.0}, "time"),
                                              ({"duration": 0.0}, "duration")])
def test_bad_pushes_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        BallPushConfig(**{"time": 0.1, "impulse": (0.0, 0.0, 0.0), **changes})


def test_bad_perturbation_settings_are_refused():
    with pytest.raises(ValueError, match="control_mass_scale"):
        BaleroConfig(control_mass_scale=0.0)
    with pytest.raises(ValueError, match="ball_sensor"):
        BaleroConfig(ball_sensor="noisy")
