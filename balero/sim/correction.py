"""JacobianTransposeCorrection: the paper's small visual-feedback term near the catch (Miyamoto et al. 1996)."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from balero.sim.config import BALL_RADIUS, CUP_FRAME_NAME, CUP_INNER_DEPTH, CUP_INNER_RADIUS


def gap_to_opening(p_CBall: np.ndarray) -> float:
    """How far the ball's surface is from the cup's opening (m), for the ball centre p_CBall in the cup frame.

    The opening is the disc of radius ``CUP_INNER_RADIUS`` at the rim, ``CUP_INNER_DEPTH`` above the cup frame's
    origin. The gap is the distance from the ball centre to that disc less ``BALL_RADIUS`` (negative when the ball
    overlaps the disc, i.e. is passing through the opening).
    """
    x, y, z = (float(c) for c in p_CBall)
    radial = max(0.0, np.hypot(x, y) - CUP_INNER_RADIUS)
    return float(np.hypot(radial, z - CUP_INNER_DEPTH) - BALL_RADIUS)


class JacobianTransposeCorrection(LeafSystem):
    """Joint torques that accelerate the cup's target point towards the ball, only while the ball is near the opening.

    tau = M(q) J^T K (p_WBall - p_WT) while the ball's surface is within ``radius`` of the cup's opening
    (``gap_to_opening``), else exactly 0. T is a point fixed in the cup frame (default: where a ball rests on the
    inner bottom), J = d p_WT / d q (3x7) its translational Jacobian and M(q) the arm's mass matrix. Added to the
    inverse-dynamics controller's torque, it adds the joint acceleration J^T K e to the arm's reference dynamics:
    the Jacobian-transpose direction, which moves T towards the ball to first order (e' J J^T e >= 0).

    Why the opening: the paper's term acts "when the ball was within 3 cm" to help the catch, i.e. while the ball
    is about to enter; measured from the resting point it would only switch on once the ball is inside.
    Why M(q) J^T and not the plain J^T K e of a spring force: against the controller's stiff tracking a spring
    small enough for the shoulder barely moves the cup, and one large enough spins the light wrist (a 0.3 rad
    wrist error was measured), tipping the cup; scaled by M(q) every joint moves by its own lever.

    .. pydrake_system::

        name: JacobianTransposeCorrection
        input_ports:
        - plant_state
        - ball_position
        output_ports:
        - generalized_force

    ``plant_state`` is the arm's [q (7, rad); v (7, rad/s)]; ``ball_position`` is p_WBall (3, m);
    ``generalized_force`` is tau (7, N m).

    Args:
        control_plant: the arm + cup plant (``MakeControlPlant``) used for the kinematics; finalized.
        gain: K (1/(m^2 s^2), radians being dimensionless): the joint acceleration per unit of J^T e. Default 2000.
        radius: the correction acts while the ball's surface is within this distance of the cup's opening (m).
            Default 0.03 (the paper's 3 cm).
        target: p_CT, the target point in the cup frame (m), shape (3,). Default (0, 0, 0.02).
    """

    def __init__(self, control_plant: MultibodyPlant, gain: float = 2000.0, radius: float = 0.03,
                 target=(0.0, 0.0, 0.02)):
        super().__init__()
        if control_plant.num_positions() != 7 or control_plant.num_velocities() != 7:
            raise ValueError(f"control_plant must have 7 positions and velocities, got "
                             f"{control_plant.num_positions()} and {control_plant.num_velocities()}")
        if not (gain >= 0 and np.isfinite(gain)):
            raise ValueError(f"gain must be >= 0 (1/(m^2 s^2)), got {gain}")
        if not radius > 0:
            raise ValueError(f"radius must be > 0 m, got {radius}")
        self._plant = control_plant
        # A scratch context for kinematics only; it holds no state of this system.
        self._plant_context = control_plant.CreateDefaultContext()
        self._cup_frame = control_plant.GetFrameByName(CUP_FRAME_NAME)
        self._world = control_plant.world_frame()
        self._gain = float(gain)
        self._radius = float(radius)
        self._target = np.asarray(target, dtype=float).reshape(3, 1)
        self._zeros = np.zeros(7)
        self._state_input = self.DeclareVectorInputPort("plant_state", 14)
        self._ball_input = self.DeclareVectorInputPort("ball_position", 3)
        self._output = self.DeclareVectorOutputPort(
            "generalized_force", 7, self._calc_generalized_force,
            prerequisites_of_calc={self._state_input.ticket(), self._ball_input.ticket()})

    @property
    def gain(self) -> float:
        """K (1/(m^2 s^2))."""
        return self._gain

    @property
    def radius(self) -> float:
        """Activation distance from the ball's surface to the cup's opening (m)."""
        return self._radius

    def is_active(self, q, p_WBall) -> bool:
        """Whether the correction acts for arm angles q (rad, (7,)) and the ball centre p_WBall (m, (3,))."""
        self._plant.SetPositions(self._plant_context, q)
        X_WC = self._cup_frame.CalcPoseInWorld(self._plant_context)
        return gap_to_opening(X_WC.inverse() @ np.asarray(p_WBall, dtype=float)) < self._radius

    def get_plant_state_input_port(self):
        return self._state_input

    def get_ball_position_input_port(self):
        return self._ball_input

    def get_generalized_force_output_port(self):
        return self._output

    def target_position(self, q) -> np.ndarray:
        """p_WT (m), shape (3,), for arm angles q (rad), shape (7,)."""
        self._plant.SetPositions(self._plant_context, q)
        return self._plant.CalcPointsPositions(self._plant_context, self._cup_frame, self._target,
                                               self._world)[:, 0]

    def _calc_generalized_force(self, context: Context, output: BasicVector) -> None:
        q = self._state_input.Eval(context)[:7]
        p_WBall = self._ball_input.Eval(context)
        if not self.is_active(q, p_WBall):  # also sets the scratch context's positions to q
            output.SetFromVector(self._zeros)
            return
        p_WT = self._plant.CalcPointsPositions(self._plant_context, self._cup_frame, self._target, self._world)[:, 0]
        J = self._plant.CalcJacobianTranslationalVelocity(self._plant_context, JacobianWrtVariable.kQDot,
                                                          self._cup_frame, self._target, self._world, self._world)
        M = self._plant.CalcMassMatrix(self._plant_context)
        output.SetFromVector(M @ (J.T @ (self._gain * (p_WBall - p_WT))))
