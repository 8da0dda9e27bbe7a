"""The configuration of the Balero world, and the fixed facts of its models (names, limits, sizes)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from balero import arm
from balero.models import generate_models as _models
from balero.sim.ball_sensor import BallSensorConfig
from balero.sim.push import BallPushConfig

JOINT_NAMES = arm.JOINT_NAMES
"""The arm's 7 joints (:data:`balero.arm.JOINT_NAMES`)."""

ARM_MODEL_URL = "package://balero/arm.sdf"
BALL_MODEL_URL = "package://balero/ball.sdf"
ARM_INSTANCE_NAME = "arm"
STRING_INSTANCE_NAME = "string"
CUP_FRAME_NAME = "cup"
"""Body frame of the cup: origin at the inner bottom centre, +z along the cup axis out of the opening."""
HAND_FRAME_NAME = "hand"
BALL_BODY_NAME = "ball"
ANCHOR_FRAME_NAME = "string_anchor"
"""Where the string is tied: the outer bottom centre of the cup, ``CUP_WALL`` below the cup frame's origin."""

# The arm's limits (balero.arm, read from models/), here for the simulation's users.
POSITION_LOWER_LIMITS = arm.POSITION_LOWER_LIMITS
POSITION_UPPER_LIMITS = arm.POSITION_UPPER_LIMITS
VELOCITY_LIMITS = arm.VELOCITY_LIMITS
TORQUE_LIMITS = arm.TORQUE_LIMITS

SHOULDER_POSITION = np.array([0.0, 0.0, _models.SHOULDER_HEIGHT])
"""Shoulder joint centre in the world (m), shape (3,)."""
SHOULDER_POSITION.setflags(write=False)

CUP_INNER_RADIUS = _models.CUP_INNER_RADIUS
CUP_INNER_DEPTH = _models.CUP_INNER_DEPTH
CUP_WALL = _models.CUP_WALL
BALL_RADIUS = _models.BALL_RADIUS
BALL_MASS = _models.BALL_MASS
UPPER_ARM_LENGTH = _models.UPPER_ARM_LENGTH
FOREARM_LENGTH = _models.FOREARM_LENGTH
HAND_LENGTH = _models.HAND_LENGTH

DEFAULT_Q0 = (0.158234, 0.110055, 0.24485, 1.096264, 0.070074, 0.293289, 0.016892)
"""Default posture (rad): upper arm slightly forward and out, elbow flexed, cup upright at about
``SHOULDER_POSITION + (0.35, 0.12, -0.30)`` m. Found with InverseKinematics (cup position and axis constraints,
nearest to a relaxed posture); ``tests/sim/test_sim_scene.py`` checks it."""
CUP_OFFSET_FROM_SHOULDER = np.array([0.35, 0.12, -0.30])
"""Where DEFAULT_Q0 puts the cup frame, relative to the shoulder (m): forward, lateral, down."""
CUP_OFFSET_FROM_SHOULDER.setflags(write=False)


def _tuple7(name: str, value) -> tuple[float, ...]:
    arr = np.broadcast_to(np.asarray(value, dtype=float), (7,)) if np.ndim(value) == 0 else np.asarray(value, float)
    if arr.shape != (7,):
        raise ValueError(f"{name} must be a scalar or have 7 entries, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class BaleroConfig:
    """Everything that configures the Balero world and its controller. Frozen and hashable (used as a cache key).

    Attributes:
        time_step: discrete plant step (s). Default 1e-3: see ``balero.sim``'s docstring for why.
        contact_approximation: discrete contact approximation, one of "sap", "similar", "lagged" (the string's
            joint limit and ball constraint need the SAP family). Default "sap".
        string_length: maximum anchor-to-ball-centre distance (m). Default 0.40 (Kober's toy).
        string_mass: mass of the bead riding on the string's length joint (kg), the string's mass. Default 0.002.
        string_damping: viscous damping of the string's direction joint (N m s). Default 0 (a free string).
        kp: inverse-dynamics position gains (1/s^2), scalar or 7 values. Default 2500 (50 rad/s bandwidth).
        kd: inverse-dynamics velocity gains (1/s), scalar or 7 values. Default 100 (critically damped with kp).
        lump_ball_mass: add the ball's and bead's mass to the control plant, at the string anchor. Default True.
        saturate_torque: clip the commanded torque to ``TORQUE_LIMITS``. Default True.
        correction_gain: Jacobian-transpose correction gain K (1/(m^2 s^2)): joint acceleration per unit of J^T e.
            Default 2000.
        correction_radius: the correction acts only while the ball's surface is within this distance of the cup's
            opening (m). Default 0.03 (the paper's 3 cm).
        catch_hold_time: the ball centre must stay inside the cup below the rim this long to declare a catch (s).
            Default 0.3.
        catch_check_period: period of the catch detector's update (s). Default 0.01.
        settle_time: how long the final posture is held after the reference ends, so a catch can be seen (s).
            Default 1.0.
        stop_after_catch: ``simulate_episode`` stops this long after a catch is declared (s); None runs the whole
            episode. Default 0.3. Stopping never changes ``caught`` or ``catch_time``.
        q0: default arm posture (rad), 7 values. Default ``DEFAULT_Q0``.
        control_mass_scale: the controller's arm model (``MakeControlPlant``: the inverse dynamics and the
            correction's mass matrix) has its link masses and inertias scaled by this, a robot whose model of
            itself is wrong (e.g. 1.05). Default 1 (exact).
        ball_sensor: how a re-planner sees the ball (``balero.sim.ball_sensor``). Default ideal.
        ball_push: a push on the ball during the episode (``balero.sim.push``), or None. Default None.
    """

    time_step: float = 1e-3
    contact_approximation: str = "sap"
    string_length: float = _models.STRING_LENGTH
    string_mass: float = 0.002
    string_damping: float = 0.0
    kp: tuple[float, ...] = (2500.0,) * 7
    kd: tuple[float, ...] = (100.0,) * 7
    lump_ball_mass: bool = True
    saturate_torque: bool = True
    correction_gain: float = 2000.0
    correction_radius: float = 0.03
    catch_hold_time: float = 0.3
    catch_check_period: float = 0.01
    settle_time: float = 1.0
    stop_after_catch: float | None = 0.3
    q0: tuple[float, ...] = field(default=DEFAULT_Q0)
    control_mass_scale: float = 1.0
    ball_sensor: BallSensorConfig = field(default_factory=BallSensorConfig.ideal)
    ball_push: BallPushConfig | None = None

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen dataclass normalisation)
        for name in ("kp", "kd", "q0"):
            set_(name, _tuple7(name, getattr(self, name)))
        if self.contact_approximation not in ("sap", "similar", "lagged"):
            raise ValueError(f"contact_approximation must be 'sap', 'similar' or 'lagged' (the string needs the "
                             f"SAP family), got {self.contact_approximation!r}")
        positive = ("time_step", "string_length", "string_mass", "correction_radius", "catch_hold_time",
                    "catch_check_period")
        for name in positive:
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be positive and finite, got {getattr(self, name)}")
        for name in ("string_damping", "correction_gain", "settle_time"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"{name} must be >= 0 and finite, got {getattr(self, name)}")
        if not (math.isfinite(self.control_mass_scale) and self.control_mass_scale > 0):
            raise ValueError(f"control_mass_scale must be > 0, got {self.control_mass_scale}")
        if not isinstance(self.ball_sensor, BallSensorConfig):
            raise ValueError(f"ball_sensor must be a BallSensorConfig, got {type(self.ball_sensor).__name__}")
        if self.ball_push is not None and not isinstance(self.ball_push, BallPushConfig):
            raise ValueError(f"ball_push must be a BallPushConfig or None, got {type(self.ball_push).__name__}")
        if self.stop_after_catch is not None and not self.stop_after_catch >= 0:
            raise ValueError(f"stop_after_catch must be None or >= 0, got {self.stop_after_catch}")
        if self.time_step > 5e-3:
            raise ValueError(f"time_step must be <= 5e-3 s for the ball-cup contact to hold, got {self.time_step}")
        q0 = np.asarray(self.q0)
        bad = np.flatnonzero((q0 < POSITION_LOWER_LIMITS) | (q0 > POSITION_UPPER_LIMITS))
        if bad.size:
            raise ValueError(f"q0 violates the joint limits of {[JOINT_NAMES[i] for i in bad]}")

    def replace(self, **changes) -> "BaleroConfig":
        """Returns a copy with ``changes`` applied (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    @property
    def correction_target(self) -> np.ndarray:
        """Where the correction pulls the ball to, in the cup frame (m): resting on the inner bottom, shape (3,)."""
        return np.array([0.0, 0.0, BALL_RADIUS])
