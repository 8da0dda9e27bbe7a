"""The models, the scene builder and the control plant."""

import numpy as np
import pytest
from pydrake.multibody.tree import JointActuatorIndex
from pydrake.systems.framework import DiagramBuilder

from balero.models import MODELS_DIR, generate_models
from balero.sim import (
    CUP_FRAME_NAME,
    CUP_OFFSET_FROM_SHOULDER,
    DEFAULT_Q0,
    JOINT_NAMES,
    POSITION_LOWER_LIMITS,
    POSITION_UPPER_LIMITS,
    SHOULDER_POSITION,
    TORQUE_LIMITS,
    VELOCITY_LIMITS,
    AddBaleroScene,
    BaleroConfig,
    MakeControlPlant,
)


def test_generated_models_are_up_to_date():
    for name, make in generate_models.GENERATED.items():
        assert (MODELS_DIR / name).read_text() == make(), f"{name} is stale: run python models/generate_models.py"


def test_control_plant_has_seven_joints_no_string_and_the_model_limits():
    plant = MakeControlPlant(BaleroConfig())
    assert plant.num_positions() == 7 and plant.num_velocities() == 7 and plant.num_actuators() == 7
    assert plant.time_step() == 0.0
    assert not plant.HasBodyNamed("ball") and not plant.HasBodyNamed("string_bead")
    for i, name in enumerate(JOINT_NAMES):
        joint = plant.GetJointByName(name)
        assert joint.position_start() == i
        np.testing.assert_allclose(joint.position_lower_limits(), [POSITION_LOWER_LIMITS[i]], atol=1e-6)
        np.testing.assert_allclose(joint.position_upper_limits(), [POSITION_UPPER_LIMITS[i]], atol=1e-6)
        np.testing.assert_allclose(joint.velocity_upper_limits(), [VELOCITY_LIMITS[i]])
        assert plant.get_joint_actuator(JointActuatorIndex(i)).effort_limit() == TORQUE_LIMITS[i]
    np.testing.assert_allclose(TORQUE_LIMITS, [90, 70, 40, 70, 15, 12, 10])


def test_lumped_ball_mass_is_optional():
    heavy, light = MakeControlPlant(BaleroConfig()), MakeControlPlant(BaleroConfig(lump_ball_mass=False))
    mass = lambda p: p.CalcTotalMass(p.CreateDefaultContext())  # noqa: E731
    assert mass(heavy) - mass(light) == pytest.approx(0.023 + 0.002)


def test_default_posture_puts_the_cup_upright_in_front_of_the_shoulder():
    plant = MakeControlPlant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.array(DEFAULT_Q0))
    X_WC = plant.GetFrameByName(CUP_FRAME_NAME).CalcPoseInWorld(context)
    np.testing.assert_allclose(X_WC.translation() - SHOULDER_POSITION, CUP_OFFSET_FROM_SHOULDER, atol=1e-3)
    np.testing.assert_allclose(X_WC.rotation().matrix()[:, 2], [0, 0, 1], atol=1e-3)
    # Human-like: the elbow is below the shoulder and behind the cup, flexed between 45 and 100 degrees.
    X_WE = plant.GetBodyByName("forearm").body_frame().CalcPoseInWorld(context)
    assert X_WE.translation()[2] < SHOULDER_POSITION[2] - 0.2
    assert X_WE.translation()[0] < X_WC.translation()[0]
    assert np.radians(45) < DEFAULT_Q0[3] < np.radians(100)


def test_scene_state_ports_and_default_ball_hanging_below_the_anchor():
    builder = DiagramBuilder()
    scene = AddBaleroScene(builder, BaleroConfig())
    plant = scene.plant
    assert plant.get_state_output_port(scene.arm).size() == 14
    assert plant.get_actuation_input_port(scene.arm).size() == 7
    assert plant.num_actuators() == 7
    assert plant.get_contact_model().name == "kPoint"
    context = plant.CreateDefaultContext()
    np.testing.assert_allclose(plant.GetPositions(context, scene.arm), DEFAULT_Q0)
    p_WA = plant.GetFrameByName("string_anchor").CalcPoseInWorld(context).translation()
    p_WB = plant.GetPositions(context, scene.string)[scene.ball_position_indices]
    np.testing.assert_allclose(p_WB, p_WA + [0, 0, -0.40], atol=1e-6)
    np.testing.assert_allclose(p_WB, plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("ball")).translation())


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="kp"):
        BaleroConfig(kp=(1.0, 2.0))
    with pytest.raises(ValueError, match="contact_approximation"):
        BaleroConfig(contact_approximation="tamsi")
    with pytest.raises(ValueError, match="time_step"):
        BaleroConfig(time_step=-1e-3)
    with pytest.raises(ValueError, match="q0"):
        BaleroConfig(q0=(0, 0, 0, -1.0, 0, 0, 0))
    assert hash(BaleroConfig()) == hash(BaleroConfig(kp=2500.0))
