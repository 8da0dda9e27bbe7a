"""BallSensor: the ball as a robot's tracker sees it, late, noisy and at a frame rate.

A robot sees the ball through a camera and a tracker: it gets a frame every ``1 / frame_rate`` seconds, each
describes the ball as it was when the frame was captured, it arrives ``latency`` seconds later, and its numbers
are off by the tracker's error. This system stands between the plant's true ball state and whatever acts on the
ball (``balero.sim.replanner.CatchReplanner``); ``BallSensorConfig.ideal()`` makes it a plain wire.

The tracker's velocity. A tracker reports the ball's velocity from its own filter over recent frames, not from the
difference of two noisy frames (which at 4 mm and 100 Hz would be off by 0.6 m/s). Its error is modelled as white,
``velocity_noise`` per axis per frame: a least-squares line through 10 frames of 4 mm noise at 100 Hz (gravity
removed, as in free flight) has a slope error of 4 mm / (10 ms * sqrt(82.5)) = 0.044 m/s, hence the default of
0.05 m/s. The model leaves out the lag such a filter has while the string pulls the ball (docs/conditioning.md §5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Context, EventStatus, LeafSystem


@dataclass(frozen=True)
class BallSensorConfig:
    """How the robot sees the ball.

    Attributes:
        position_noise: standard deviation of each measured position coordinate (m). Default 0.004.
        velocity_noise: standard deviation of each measured velocity coordinate (m/s), the tracker's velocity
            estimate (see the module docstring). Default 0.05.
        latency: a frame is delivered this long after it was captured (s). Default 0.025.
        frame_rate: frames per second (Hz), or None for an ideal sensor that reports the true state at every
            instant (then noise and latency must be 0). Default 100.
    """

    position_noise: float = 0.004
    velocity_noise: float = 0.05
    latency: float = 0.025
    frame_rate: float | None = 100.0

    def __post_init__(self):
        for name in ("position_noise", "velocity_noise", "latency"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0 and finite, got {value}")
        if self.frame_rate is None:
            if self.position_noise or self.velocity_noise or self.latency:
                raise ValueError("an ideal sensor (frame_rate None) has no noise and no latency; give a frame_rate")
        elif not (math.isfinite(self.frame_rate) and self.frame_rate > 0):
            raise ValueError(f"frame_rate must be a positive rate in Hz or None, got {self.frame_rate}")

    @classmethod
    def ideal(cls) -> "BallSensorConfig":
        """The true ball state at every instant."""
        return cls(position_noise=0.0, velocity_noise=0.0, latency=0.0, frame_rate=None)

    @property
    def is_ideal(self) -> bool:
        return self.frame_rate is None


_FRAME = 7
"""A buffered frame: capture time (s), position (3, m), velocity (3, m/s)."""


class BallSensor(LeafSystem):
    """Frames of the ball's state, captured at ``frame_rate``, delivered ``latency`` later, with noise.

    .. pydrake_system::

        name: BallSensor
        input_ports:
        - ball_state
        output_ports:
        - observed_ball_state
        - capture_time

    ``ball_state`` is the true [p_WBall (3, m); v_WBall (3, m/s)]. ``observed_ball_state`` is the newest delivered
    frame, [p (3, m); v (3, m/s)] as measured at its capture time, and ``capture_time`` (1, s) that time; before
    the first frame is delivered both are NaN. With an ideal config the outputs are the input and the current
    time (direct feedthrough, no state).

    Discrete state: the frames captured but not yet superseded, newest first (capture time NaN where empty), as
    many as can be in flight during ``latency`` plus the one being shown. A periodic update at ``1 / frame_rate``
    from t = 0 captures a frame.

    Randomness: the noise of frame n is drawn from ``np.random.default_rng([seed, n])``, the seed being a numeric
    parameter of the context (``SetSeed``), so a context replays exactly what it holds and calcs draw nothing.

    Args:
        config: the sensor's settings; default ``BallSensorConfig()`` (4 mm, 0.05 m/s, 25 ms, 100 Hz).
        seed: the default noise seed (a non-negative integer). Default 0.
    """

    def __init__(self, config: BallSensorConfig | None = None, seed: int = 0):
        super().__init__()
        self.config = config = config or BallSensorConfig()
        self._input = self.DeclareVectorInputPort("ball_state", 6)
        if config.is_ideal:
            self._seed_index = None
            self._state_output = self.DeclareVectorOutputPort(
                "observed_ball_state", 6, lambda context, out: out.SetFromVector(self._input.Eval(context)),
                prerequisites_of_calc={self._input.ticket()})
            self._time_output = self.DeclareVectorOutputPort(
                "capture_time", 1, lambda context, out: out.SetAtIndex(0, context.get_time()),
                prerequisites_of_calc={self.time_ticket()})
            self.set_name("ball_sensor")
            return
        self._period = 1.0 / float(config.frame_rate)
        self._latency = float(config.latency)
        self._n_frames = int(math.floor(self._latency / self._period + 1e-9)) + 2
        self._scale = np.array([config.position_noise] * 3 + [config.velocity_noise] * 3)
        self._seed_index = self.DeclareNumericParameter(BasicVector([float(_check_seed(seed))]))
        empty = np.full((self._n_frames, _FRAME), np.nan)
        self._buffer_index = self.DeclareDiscreteState(empty.ravel())
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._capture)
        needs = {self.time_ticket(), self.all_state_ticket()}
        self._state_output = self.DeclareVectorOutputPort("observed_ball_state", 6, self._calc_state,
                                                          prerequisites_of_calc=needs)
        self._time_output = self.DeclareVectorOutputPort("capture_time", 1, self._calc_time,
                                                         prerequisites_of_calc=needs)
        self.set_name("ball_sensor")

    def get_ball_state_input_port(self):
        return self._input

    def get_observed_ball_state_output_port(self):
        return self._state_output

    def get_capture_time_output_port(self):
        return self._time_output

    def SetSeed(self, context: Context, seed: int) -> None:
        """Seeds the noise of the frames ``context`` will capture (no effect on an ideal sensor)."""
        if self._seed_index is not None:
            context.get_mutable_numeric_parameter(self._seed_index).SetAtIndex(0, float(_check_seed(seed)))

    def _capture(self, context: Context, discrete_state) -> EventStatus:
        t = context.get_time()
        frame_number = int(round(t / self._period))
        seed = int(context.get_numeric_parameter(self._seed_index).GetAtIndex(0))
        noise = self._scale * np.random.default_rng([seed, frame_number]).standard_normal(6)
        buffer = context.get_discrete_state(self._buffer_index).get_value().reshape(self._n_frames, _FRAME)
        new = np.empty_like(buffer)
        new[1:] = buffer[:-1]
        new[0, 0] = t
        new[0, 1:] = self._input.Eval(context) + noise
        discrete_state.get_mutable_vector(self._buffer_index).SetFromVector(new.ravel())
        return EventStatus.Succeeded()

    def _delivered(self, context: Context) -> np.ndarray | None:
        """The newest frame whose latency has passed, or None."""
        buffer = context.get_discrete_state(self._buffer_index).get_value().reshape(self._n_frames, _FRAME)
        now = context.get_time() + 1e-9  # a frame due exactly now is delivered now
        for frame in buffer:
            if frame[0] + self._latency <= now:  # NaN (empty) compares False
                return frame
        return None

    def _calc_state(self, context: Context, output) -> None:
        frame = self._delivered(context)
        output.SetFromVector(np.full(6, np.nan) if frame is None else frame[1:])

    def _calc_time(self, context: Context, output) -> None:
        frame = self._delivered(context)
        output.SetAtIndex(0, np.nan if frame is None else frame[0])


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or int(seed) != seed or seed < 0 or seed >= 2 ** 53:
        raise ValueError(f"seed must be an integer in [0, 2**53), got {seed!r}")
    return int(seed)
