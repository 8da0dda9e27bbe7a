"""BallStateEstimator: the ball's state filtered from a noisy sensor's frames, with the forward model as its motion.

A re-planner that trusted each frame alone would chase the sensor's noise: 5 cm/s of velocity error is 5 cm at
a catch one second ahead. This system fuses every frame (the re-planner updates at a tenth of the frame rate) into
one estimate, predicting the ball from frame to frame with the forward model of ball and string
(``balero.ballistics``) along the cup path the arm has actually taken, then moving the prediction towards the
frame by a fixed fraction (an alpha filter per coordinate, docs/conditioning.md §5): with gain a, white noise of
standard deviation s becomes s * sqrt(a / (2 - a)) (0.33 s at the default a = 0.2), and the forward model's
error between two frames (millimetres at 100 Hz) is what the estimate lags by.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import Context, EventStatus, LeafSystem

from balero import ballistics
from balero.sim.kinematics import cup_poses

DEFAULT_GAIN = 0.2
"""The estimator's default gain, for positions and velocities alike."""
_CUP_HISTORY = 16
"""Cup positions kept (one per update): 0.15 s at 100 Hz, more than a sensor's latency."""


def estimate_noise(noise: float, gain: float) -> float:
    """Standard deviation of an alpha filter's estimate of a constant seen with white noise ``noise``."""
    return noise * math.sqrt(gain / (2.0 - gain))


class BallStateEstimator(LeafSystem):
    """The ball's [p; v] at the newest frame's capture time, fused over all frames so far.

    .. pydrake_system::

        name: BallStateEstimator
        input_ports:
        - observed_ball_state
        - capture_time
        - arm_state
        output_ports:
        - estimated_ball_state
        - estimate_time

    ``observed_ball_state`` and ``capture_time`` are a ``BallSensor``'s outputs ([p (3, m); v (3, m/s)] and s);
    ``arm_state`` the arm's [q (7, rad); v (7, rad/s)], whose cup positions the motion model follows.
    ``estimated_ball_state`` is [p (3, m); v (3, m/s)] at ``estimate_time`` (1, s; NaN before the first frame).

    Discrete state: the estimate ([t, p, v]) and the last ``_CUP_HISTORY`` cup positions with their times. A
    periodic update at the sensor's frame period records the cup and fuses a frame when a new one has arrived.

    Args:
        period: the sensor's frame period (s).
        position_gain, velocity_gain: the fraction of a frame's innovation taken (0 < gain <= 1). Default 0.2.
        geometry: the forward model's sizes; default the Drake world's.
    """

    def __init__(self, period: float, position_gain: float = DEFAULT_GAIN, velocity_gain: float = DEFAULT_GAIN,
                 geometry: ballistics.CupBallGeometry | None = None):
        super().__init__()
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0 s, got {period}")
        for name, gain in (("position_gain", position_gain), ("velocity_gain", velocity_gain)):
            if not 0.0 < gain <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {gain}")
        self.period = float(period)
        self._gains = np.array([position_gain] * 3 + [velocity_gain] * 3)
        self.geometry = geometry or ballistics.SIM_GEOMETRY
        self._ball_input = self.DeclareVectorInputPort("observed_ball_state", 6)
        self._capture_input = self.DeclareVectorInputPort("capture_time", 1)
        self._arm_input = self.DeclareVectorInputPort("arm_state", 14)
        self._estimate_index = self.DeclareDiscreteState(np.full(7, np.nan))
        self._cup_index = self.DeclareDiscreteState(np.full(4 * _CUP_HISTORY, np.nan))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self._state_output = self.DeclareVectorOutputPort(
            "estimated_ball_state", 6, lambda c, out: out.SetFromVector(self._estimate(c)[1:]),
            prerequisites_of_calc={self.all_state_ticket()})
        self._time_output = self.DeclareVectorOutputPort(
            "estimate_time", 1, lambda c, out: out.SetAtIndex(0, self._estimate(c)[0]),
            prerequisites_of_calc={self.all_state_ticket()})
        self.set_name("ball_estimator")

    def get_observed_ball_state_input_port(self):
        return self._ball_input

    def get_capture_time_input_port(self):
        return self._capture_input

    def get_arm_state_input_port(self):
        return self._arm_input

    def get_estimated_ball_state_output_port(self):
        return self._state_output

    def get_estimate_time_output_port(self):
        return self._time_output

    def _estimate(self, context: Context) -> np.ndarray:
        return context.get_discrete_state(self._estimate_index).get_value()

    def _update(self, context: Context, discrete_state) -> EventStatus:
        t = context.get_time()
        history = context.get_discrete_state(self._cup_index).get_value().reshape(_CUP_HISTORY, 4).copy()
        history[1:] = history[:-1]
        history[0, 0] = t
        history[0, 1:] = cup_poses(self._arm_input.Eval(context)[:7])[0]
        discrete_state.get_mutable_vector(self._cup_index).SetFromVector(history.ravel())
        capture_time = float(self._capture_input.Eval(context)[0])
        estimate = self._estimate(context)
        new_frame = np.isfinite(capture_time) and not capture_time <= estimate[0] + 1e-9  # NaN estimate: the first
        if not new_frame:
            return EventStatus.Succeeded()
        frame = self._ball_input.Eval(context)
        if not np.isfinite(estimate[0]):
            new = np.concatenate([[capture_time], frame])  # the first frame as it is
        else:
            predicted = self._predict(estimate, capture_time, history)
            new = np.concatenate([[capture_time], predicted + self._gains * (frame - predicted)])
        discrete_state.get_mutable_vector(self._estimate_index).SetFromVector(new)
        return EventStatus.Succeeded()

    def _predict(self, estimate: np.ndarray, t_new: float, history: np.ndarray) -> np.ndarray:
        """[p; v] at ``t_new`` from the estimate at its time, along the recorded cup path (linear in between)."""
        t_old = float(estimate[0])
        known = history[np.isfinite(history[:, 0])][::-1]  # oldest first
        dt = 1e-3
        steps = max(int(round((t_new - t_old) / dt)), 1)
        times = t_old + np.arange(steps + 1) * ((t_new - t_old) / steps)
        cup = np.stack([np.interp(times, known[:, 0], known[:, k]) for k in (1, 2, 3)], axis=1)
        path, velocity = ballistics.fly(cup[None], (t_new - t_old) / steps, self.geometry,
                                        ball_start=(estimate[1:4], estimate[4:7]))
        return np.concatenate([path[0, -1], velocity[0]])
