"""The one scene builder (the only place the simulated MultibodyPlant is built) and the controller's plant."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    ModelInstanceIndex,
    PrismaticJoint,
    SpatialInertia,
    UniversalJoint,
    UnitInertia,
)
from pydrake.systems.framework import Context, DiagramBuilder

from balero.models import MODELS_DIR
from balero.sim.config import (
    ANCHOR_FRAME_NAME,
    ARM_MODEL_URL,
    BALL_BODY_NAME,
    BALL_MASS,
    BALL_MODEL_URL,
    CUP_FRAME_NAME,
    CUP_WALL,
    BaleroConfig,
)


def _parser(plant: MultibodyPlant) -> Parser:
    parser = Parser(plant)
    # Resolve package://balero/ from the installed package itself, so a wheel install finds its models.
    parser.package_map().AddPackageXml(str(MODELS_DIR / "package.xml"))
    return parser


def _anchor_pose() -> RigidTransform:
    """X_CA: the string anchor in the cup frame, at the outer bottom centre, axes parallel to the cup's."""
    return RigidTransform([0.0, 0.0, -CUP_WALL])


@dataclass(frozen=True)
class BaleroScene:
    """Handles to what ``AddBaleroScene`` built.

    Attributes:
        plant: the finalized discrete MultibodyPlant (arm, cup, string, ball).
        scene_graph: its SceneGraph.
        arm: model instance of the torso, arm and cup; its state port has exactly 14 entries [q; v].
        string: model instance of the string and ball.
        config: the configuration the scene was built with.
        string_direction_joint: UniversalJoint at the anchor (the string's direction).
        string_length_joint: PrismaticJoint with limits [0, L] (the string's length; the upper limit makes it taut).
        ball_position_indices: indices of the ball centre's world position (m) in the string instance's state,
            shape (3,).
        ball_velocity_indices: indices of the ball centre's world velocity (m/s) in the string instance's state,
            shape (3,).
    """

    plant: MultibodyPlant
    scene_graph: object
    arm: ModelInstanceIndex
    string: ModelInstanceIndex
    config: BaleroConfig
    string_direction_joint: UniversalJoint
    string_length_joint: PrismaticJoint
    ball_position_indices: np.ndarray
    ball_velocity_indices: np.ndarray


def AddBaleroScene(builder: DiagramBuilder, config: BaleroConfig | None = None) -> BaleroScene:
    """Adds the Balero world to ``builder``: a discrete MultibodyPlant (SAP, point contact) and its SceneGraph.

    The string is a "telescoping unilateral string": a UniversalJoint at the anchor gives its direction, a
    PrismaticJoint with position limits [0, L] its length (SAP enforces the upper limit one-sidedly, so the string
    is inextensible when taut, slack otherwise, and never pushes), a light bead rides on it, and the free ball is
    pinned to the bead with a ball constraint so it can spin and roll. See ``docs/physics.md`` §6
    for why chains of links are worse (they act as a rod in compression).

    Contact is point contact between the ball and the cup only (a bottom cylinder plus 16 wall boxes, 1 cm thick,
    mu 0.6/0.5). The arm, torso and string have no collision geometry, so the ball passes through the arm, as in
    the probe; a researcher adding arm collision should decide on ball-hand filtering.

    Args:
        builder: the diagram builder to add to.
        config: the configuration; default ``BaleroConfig()``.

    Returns:
        The scene's handles; the plant is finalized.
    """
    config = config or BaleroConfig()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.time_step,
                             discrete_contact_approximation=config.contact_approximation,
                             contact_model="point"),
        builder)
    parser = _parser(plant)
    (arm,) = parser.AddModels(url=ARM_MODEL_URL)
    (string,) = parser.AddModels(url=BALL_MODEL_URL)
    cup = plant.GetBodyByName(CUP_FRAME_NAME, arm)
    ball = plant.GetBodyByName(BALL_BODY_NAME, string)

    anchor = plant.AddFrame(FixedOffsetFrame(ANCHOR_FRAME_NAME, cup.body_frame(), _anchor_pose()))
    # The direction body and the bead carry no geometry; the direction body's mass is kept tiny but nonzero.
    direction = plant.AddRigidBody("string_direction", string,
                                   SpatialInertia(1e-5, np.zeros(3), UnitInertia.SolidSphere(0.005)))
    bead = plant.AddRigidBody("string_bead", string,
                              SpatialInertia(config.string_mass, np.zeros(3), UnitInertia.SolidSphere(0.005)))
    universal = plant.AddJoint(UniversalJoint("string_direction", anchor, direction.body_frame(),
                                              config.string_damping))
    prismatic = plant.AddJoint(PrismaticJoint("string_length", direction.body_frame(), bead.body_frame(),
                                              [0.0, 0.0, -1.0], pos_lower_limit=0.0,
                                              pos_upper_limit=config.string_length, damping=0.0))
    plant.AddBallConstraint(bead, np.zeros(3), ball, np.zeros(3))
    plant.Finalize()
    prismatic.set_default_translation(config.string_length)

    # Free-body positions are [quaternion (4), position (3)]; map their plant-wide indices into the string
    # instance's own [q; v] (what its state output port carries).
    marker = np.zeros(plant.num_positions())
    marker[ball.floating_positions_start() + 4: ball.floating_positions_start() + 7] = [1.0, 2.0, 3.0]
    in_instance = plant.GetPositionsFromArray(string, marker)
    ball_position_indices = np.array([int(np.flatnonzero(in_instance == k)[0]) for k in (1.0, 2.0, 3.0)])
    # Free-body velocities are [angular (3), translational (3)], after the instance's positions in its state.
    marker = np.zeros(plant.num_velocities())
    marker[ball.floating_velocities_start_in_v() + 3: ball.floating_velocities_start_in_v() + 6] = [1.0, 2.0, 3.0]
    in_instance = plant.GetVelocitiesFromArray(string, marker)
    ball_velocity_indices = plant.num_positions(string) + np.array(
        [int(np.flatnonzero(in_instance == k)[0]) for k in (1.0, 2.0, 3.0)])
    scene = BaleroScene(plant=plant, scene_graph=scene_graph, arm=arm, string=string, config=config,
                        string_direction_joint=universal, string_length_joint=prismatic,
                        ball_position_indices=ball_position_indices, ball_velocity_indices=ball_velocity_indices)
    _set_default_state(scene)
    return scene


def _set_default_state(scene: BaleroScene) -> None:
    """Makes the plant's default context consistent: arm at q0, ball hanging straight down on a taut string."""
    plant = scene.plant
    context = plant.CreateDefaultContext()
    plant.SetDefaultPositions(scene.arm, np.asarray(scene.config.q0))
    SetBaleroInitialState(scene, context, np.asarray(scene.config.q0))
    scene.string_direction_joint.set_default_angles(scene.string_direction_joint.get_angles(context))
    ball = plant.GetBodyByName(BALL_BODY_NAME, scene.string)
    plant.SetDefaultFloatingBaseBodyPose(ball, plant.EvalBodyPoseInWorld(context, ball))


def string_direction_angles(d_A: np.ndarray) -> tuple[float, float]:
    """Universal-joint angles that point the string (the direction body's -z axis) along ``d_A``.

    Drake's UniversalJoint has R_FM = Rx(q0) Ry(q1), so -z_M in F is (-sin q1, cos q1 sin q0, -cos q1 cos q0).

    Args:
        d_A: unit direction from the anchor towards the ball, in the anchor frame, shape (3,).

    Returns:
        (q0, q1) in rad.
    """
    d = np.asarray(d_A, dtype=float) / np.linalg.norm(d_A)
    q1 = float(np.arcsin(np.clip(-d[0], -1.0, 1.0)))
    q0 = float(np.arctan2(d[1], -d[2]))
    return q0, q1


def SetBaleroInitialState(scene: BaleroScene, plant_context: Context, q_arm, v_arm=None,
                          ball_position_in_cup=None) -> None:
    """Puts the arm at ``q_arm`` (at rest unless ``v_arm``) with the ball hanging straight down on a taut string.

    Args:
        scene: the scene.
        plant_context: the plant's context (``plant.GetMyMutableContextFromRoot(root_context)``).
        q_arm: arm joint angles (rad), shape (7,).
        v_arm: arm joint velocities (rad/s), shape (7,); default zeros. The ball starts with the bead's velocity.
        ball_position_in_cup: put the ball centre here instead, in the cup frame (m), shape (3,); it must be
            within the string length of the anchor. Default None (hanging straight down, string taut).

    Raises:
        ValueError: on wrong shapes or a ball position out of the string's reach.
    """
    plant = scene.plant
    q_arm = np.asarray(q_arm, dtype=float)
    v_arm = np.zeros(7) if v_arm is None else np.asarray(v_arm, dtype=float)
    if q_arm.shape != (7,) or v_arm.shape != (7,):
        raise ValueError(f"q_arm and v_arm must have shape (7,), got {q_arm.shape} and {v_arm.shape}")
    plant.SetPositions(plant_context, scene.arm, q_arm)
    plant.SetVelocities(plant_context, scene.arm, v_arm)
    X_WA = plant.GetFrameByName(ANCHOR_FRAME_NAME).CalcPoseInWorld(plant_context)
    if ball_position_in_cup is None:
        length = scene.config.string_length
        d_A = X_WA.rotation().inverse() @ np.array([0.0, 0.0, -1.0])
    else:
        p_AB = _anchor_pose().inverse() @ np.asarray(ball_position_in_cup, dtype=float).reshape(3)
        length = float(np.linalg.norm(p_AB))
        if not 0.0 < length <= scene.config.string_length:
            raise ValueError(f"ball_position_in_cup is {length:.3f} m from the anchor; the string reaches "
                             f"{scene.config.string_length} m")
        d_A = p_AB / length
    a0, a1 = string_direction_angles(d_A)
    scene.string_direction_joint.set_angles(plant_context, [a0, a1])
    scene.string_direction_joint.set_angular_rates(plant_context, [0.0, 0.0])
    scene.string_length_joint.set_translation(plant_context, length)
    scene.string_length_joint.set_translation_rate(plant_context, 0.0)
    bead = plant.GetBodyByName("string_bead", scene.string)
    ball = plant.GetBodyByName(BALL_BODY_NAME, scene.string)
    plant.SetFreeBodyPose(plant_context, ball, RigidTransform(plant.EvalBodyPoseInWorld(plant_context, bead)
                                                              .translation()))
    plant.SetFreeBodySpatialVelocity(plant_context, ball,
                                     plant.EvalBodySpatialVelocityInWorld(plant_context, bead))


def _scaled_inertias(scale: float) -> str:
    """The arm's SDF with every link's mass and rotational inertia times ``scale``: a controller whose model of
    the arm is wrong by that factor (Drake sets a body's default inertia only when it is parsed)."""
    import re

    text = (MODELS_DIR / "arm.sdf").read_text()
    tags = "mass|ixx|iyy|izz|ixy|ixz|iyz"
    return re.sub(rf"<({tags})>([^<]+)</\1>", lambda m: f"<{m[1]}>{float(m[2]) * scale!r}</{m[1]}>", text)


def MakeControlPlant(config: BaleroConfig | None = None) -> MultibodyPlant:
    """Builds the controller's plant: the arm and the cup welded to its hand, no string and no ball.

    This is the plant that ``InverseDynamicsController`` uses and that planners use for InverseKinematics: a
    continuous (time_step 0), finalized plant with 7 positions, 7 velocities and 7 actuators, in the order of
    ``JOINT_NAMES``. Frames: ``"cup"`` (origin at the inner bottom centre, +z out of the opening), ``"hand"``,
    ``"string_anchor"``.

    Args:
        config: the configuration; default ``BaleroConfig()``. With ``config.lump_ball_mass`` the ball's and the
            bead's mass is added as a point mass at the string anchor, where a hanging ball's weight acts. With
            ``config.control_mass_scale`` the arm's link masses and inertias are scaled (a wrong model of the arm).

    Returns:
        The finalized control plant.
    """
    config = config or BaleroConfig()
    plant = MultibodyPlant(0.0)
    parser = _parser(plant)
    if config.control_mass_scale == 1.0:
        (arm,) = parser.AddModels(url=ARM_MODEL_URL)
    else:
        (arm,) = parser.AddModelsFromString(_scaled_inertias(config.control_mass_scale), "sdf")
    cup = plant.GetBodyByName(CUP_FRAME_NAME, arm)
    plant.AddFrame(FixedOffsetFrame(ANCHOR_FRAME_NAME, cup.body_frame(), _anchor_pose()))
    if config.lump_ball_mass:
        lumped = plant.AddRigidBody("lumped_ball", arm,
                                    SpatialInertia(BALL_MASS + config.string_mass, np.zeros(3),
                                                   UnitInertia.SolidSphere(0.01)))
        plant.WeldFrames(cup.body_frame(), lumped.body_frame(), _anchor_pose())
    plant.Finalize()
    return plant
