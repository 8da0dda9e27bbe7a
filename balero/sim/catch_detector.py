"""CatchDetector: declares a catch once the ball centre has stayed inside the cup, below the rim, long enough."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from balero.sim.config import CUP_FRAME_NAME, CUP_INNER_DEPTH, CUP_INNER_RADIUS


def ball_inside_cup(p_CBall: np.ndarray, inner_radius: float = CUP_INNER_RADIUS,
                    depth: float = CUP_INNER_DEPTH) -> bool:
    """Whether the ball centre, p_CBall (m, cup frame, shape (3,)), is inside the cup volume below the rim.

    Geometric, so independent of the contact model: it ignores a ball flying past outside the cylinder and a ball
    balanced on the rim (centre above the rim).
    """
    x, y, z = p_CBall
    return bool(x * x + y * y < inner_radius * inner_radius and 0.0 < z < depth)


class CatchDetector(LeafSystem):
    """Watches the ball in the cup frame and latches the time a catch is declared.

    Every ``period`` seconds it checks whether the ball centre is inside the cup below the rim
    (``ball_inside_cup``). A catch is declared at the first check at which the ball has been inside at every check
    for at least ``hold_time``; it is latched (never undone), so ``catch_time`` is the moment of declaration.

    .. pydrake_system::

        name: CatchDetector
        input_ports:
        - plant_state
        - ball_position
        output_ports:
        - caught
        - catch_time

    ``plant_state`` is the arm's [q; v] (14); ``ball_position`` is p_WBall (3, m); ``caught`` is 1.0 once caught,
    else 0.0 (1); ``catch_time`` is the declaration time (1, s), NaN until then.

    Discrete state: [entered_time (s, NaN while outside), catch_time (s, NaN until caught)].

    Args:
        control_plant: the arm + cup plant (``MakeControlPlant``) used for the cup pose; finalized.
        hold_time: how long the ball must stay inside (s). Default 0.3.
        period: check period (s). Default 0.01.
    """

    def __init__(self, control_plant: MultibodyPlant, hold_time: float = 0.3, period: float = 0.01):
        super().__init__()
        if not hold_time > 0 or not period > 0:
            raise ValueError(f"hold_time and period must be positive, got {hold_time} and {period}")
        self._plant = control_plant
        self._plant_context = control_plant.CreateDefaultContext()  # scratch, for kinematics only
        self._cup_frame = control_plant.GetFrameByName(CUP_FRAME_NAME)
        self._hold_time = float(hold_time)
        # A tolerance of a hundredth of a period absorbs floating-point drift in the event times.
        self._hold_tolerance = 1e-2 * period
        self._state_input = self.DeclareVectorInputPort("plant_state", 14)
        self._ball_input = self.DeclareVectorInputPort("ball_position", 3)
        self._state_index = self.DeclareDiscreteState(np.array([np.nan, np.nan]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self._caught_output = self.DeclareVectorOutputPort(
            "caught", 1, self._calc_caught, prerequisites_of_calc={self.xd_ticket()})
        self._catch_time_output = self.DeclareVectorOutputPort(
            "catch_time", 1, self._calc_catch_time, prerequisites_of_calc={self.xd_ticket()})

    @property
    def hold_time(self) -> float:
        return self._hold_time

    def get_plant_state_input_port(self):
        return self._state_input

    def get_ball_position_input_port(self):
        return self._ball_input

    def get_caught_output_port(self):
        return self._caught_output

    def get_catch_time_output_port(self):
        return self._catch_time_output

    def ball_in_cup_frame(self, q, p_WBall) -> np.ndarray:
        """p_CBall (m), shape (3,), for arm angles q (rad, (7,)) and the ball centre p_WBall (m, (3,))."""
        self._plant.SetPositions(self._plant_context, q)
        X_WC = self._cup_frame.CalcPoseInWorld(self._plant_context)
        return X_WC.inverse() @ np.asarray(p_WBall, dtype=float)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        entered, caught_at = context.get_discrete_state(self._state_index).value()
        if not np.isnan(caught_at):
            return
        t = context.get_time()
        inside = ball_inside_cup(self.ball_in_cup_frame(self._state_input.Eval(context)[:7],
                                                        self._ball_input.Eval(context)))
        if not inside:
            entered = np.nan
        elif np.isnan(entered):
            entered = t
        if inside and t - entered >= self._hold_time - self._hold_tolerance:
            caught_at = t
        discrete_state.get_mutable_vector(self._state_index).SetFromVector([entered, caught_at])

    def _calc_caught(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, 0.0 if np.isnan(context.get_discrete_state(self._state_index).value()[1]) else 1.0)

    def _calc_catch_time(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._state_index).value()[1])

    def caught(self, context: Context) -> bool:
        """Whether a catch has been declared, from this system's context."""
        return not np.isnan(context.get_discrete_state(self._state_index).value()[1])

    def catch_time(self, context: Context) -> float:
        """When the catch was declared (s), NaN if not, from this system's context."""
        return float(context.get_discrete_state(self._state_index).value()[1])

