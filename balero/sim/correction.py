"""JacobianTransposeCorrection: the paper's small visual-feedback term near the catch (Miyamoto et al. 1996)."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from balero.sim.config import CUP_FRAME_NAME


class JacobianTransposeCorrection(LeafSystem):
    """Joint torques that pull the cup's target point towards the ball, only while the ball is close.

    tau = J^T K (p_WBall - p_WT) when |p_WBall - p_WT| < radius, else exactly 0, where T is a point fixed in the cup
    frame (default: where a ball rests on the inner bottom) and J = d p_WT / d q (3x7) is its translational
    Jacobian. It is the joint torque of a spring force K (p_WBall - p_WT) applied at T, so by virtual work
    tau . dq = F . dp_WT.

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
        gain: stiffness K (N/m). Default 100.
        radius: activation radius (m). Default 0.03.
        target: p_CT, the target point in the cup frame (m), shape (3,). Default (0, 0, 0.02).
    """

    def __init__(self, control_plant: MultibodyPlant, gain: float = 100.0, radius: float = 0.03,
                 target=(0.0, 0.0, 0.02)):
        super().__init__()
        if control_plant.num_positions() != 7 or control_plant.num_velocities() != 7:
            raise ValueError(f"control_plant must have 7 positions and velocities, got "
                             f"{control_plant.num_positions()} and {control_plant.num_velocities()}")
        if not (gain >= 0 and np.isfinite(gain)):
            raise ValueError(f"gain must be >= 0 N/m, got {gain}")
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
        """K (N/m)."""
        return self._gain

    @property
    def radius(self) -> float:
        """Activation radius (m)."""
        return self._radius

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
        p_WT = self.target_position(q)
        error = p_WBall - p_WT
        if error @ error >= self._radius * self._radius:
            output.SetFromVector(self._zeros)
            return
        J = self._plant.CalcJacobianTranslationalVelocity(self._plant_context, JacobianWrtVariable.kQDot,
                                                          self._cup_frame, self._target, self._world, self._world)
        output.SetFromVector(J.T @ (self._gain * error))
