"""Batched forward kinematics of balero's arm in numpy: the cup frame for many postures at once.

Drake's ``MultibodyPlant`` computes a pose per context, which costs microseconds per posture; predicting the
ball for a few hundred candidate movements of a few thousand steps each needs millions of postures, so this
module evaluates the same kinematic chain (read from ``models/generate_models.py``, the numbers the SDF is
written from) vectorised over any leading shape. ``tests/sim/test_kinematics.py`` checks it against the plant.

Every joint frame of the model is aligned with the world at q = 0 (links hang along -z), so each joint is a
translation in its parent followed by a rotation about a fixed unit axis.
"""

from __future__ import annotations

import numpy as np

from balero.models import generate_models as _models

_TORSO_IN_WORLD = np.array([0.0, -0.19, _models.SHOULDER_HEIGHT - 0.25])
_JOINT_OFFSETS = np.array([j[4] for j in _models.JOINTS], dtype=float)   # (7, 3) in the parent frame
_JOINT_AXES = np.array([j[3] for j in _models.JOINTS], dtype=float)      # (7, 3) unit axes
_CUP_IN_HAND = np.array(_models.CUP_IN_HAND_XYZ, dtype=float)
# The cup link is rotated by +90 deg about the hand's y axis: its +z (the cup axis) is the hand's +x.
_R_HAND_CUP = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


def _axis_rotations(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about a fixed unit ``axis`` by ``angle`` (...) (Rodrigues)."""
    c, s = np.cos(angle)[..., None, None], np.sin(angle)[..., None, None]
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def cup_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cup frame in the world for joint angles ``q``.

    Args:
        q: joint angles (rad), shape (..., 7), in ``balero.sim.JOINT_NAMES`` order.

    Returns:
        ``(position, axis)``: the cup frame's origin, the inner bottom centre (m), and its +z axis, the cup's
        axis out of the opening (unit), each of shape (..., 3).

    Raises:
        ValueError: if the last dimension of ``q`` is not 7.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (7,):
        raise ValueError(f"joint angles must have 7 entries in their last dimension, got shape {q.shape}")
    rotation = np.broadcast_to(np.eye(3), q.shape[:-1] + (3, 3))
    position = np.broadcast_to(_TORSO_IN_WORLD, q.shape[:-1] + (3,))
    for j in range(7):
        position = position + rotation @ _JOINT_OFFSETS[j]
        rotation = rotation @ _axis_rotations(_JOINT_AXES[j], q[..., j])
    position = position + rotation @ _CUP_IN_HAND
    axis = rotation @ _R_HAND_CUP[:, 2]
    return position, axis
