"""BallPush: a short external push on the ball at a set time, a disturbance a real robot meets."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import LeafSystem


@dataclass(frozen=True)
class BallPushConfig:
    """A push on the ball: a constant world force over ``duration`` from ``time`` that gives it ``impulse``.

    Attributes:
        time: when the push starts (s, episode time).
        impulse: the momentum it gives the ball (N s, world frame), 3 values; a 23 g ball gains impulse / 0.023 m/s.
        duration: how long the force acts (s). Default 0.01.
    """

    time: float
    impulse: tuple[float, float, float]
    duration: float = 0.01

    def __post_init__(self):
        impulse = tuple(float(x) for x in np.asarray(self.impulse, dtype=float).ravel())
        if len(impulse) != 3 or not all(math.isfinite(x) for x in impulse):
            raise ValueError(f"impulse must be 3 finite values (N s), got {self.impulse}")
        object.__setattr__(self, "impulse", impulse)
        if not (math.isfinite(self.time) and self.time >= 0):
            raise ValueError(f"time must be >= 0 s, got {self.time}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0 s, got {self.duration}")


class BallPush(LeafSystem):
    """Outputs the push as the plant's externally applied spatial force on the ball (empty outside the push).

    .. pydrake_system::

        name: BallPush
        output_ports:
        - spatial_forces

    ``spatial_forces`` is a list of ``ExternallyAppliedSpatialForce`` for the plant's
    ``get_applied_spatial_force_input_port()``: impulse / duration (N) at the ball's centre while the push acts.

    Args:
        ball: the plant's ball body.
        push: when and how hard.
    """

    def __init__(self, ball, push: BallPushConfig):
        super().__init__()
        self.push = push
        force = ExternallyAppliedSpatialForce()
        force.body_index = ball.index()
        force.p_BoBq_B = np.zeros(3)
        force.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(push.impulse) / push.duration)
        self._pushing = [force]
        self.DeclareAbstractOutputPort("spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
                                       self._calc, prerequisites_of_calc={self.time_ticket()})
        self.set_name("ball_push")

    def _calc(self, context, output) -> None:
        t = context.get_time()
        on = self.push.time <= t < self.push.time + self.push.duration
        output.set_value(self._pushing if on else [])
