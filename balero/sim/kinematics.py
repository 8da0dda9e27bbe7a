"""Batched forward kinematics of balero's arm, compiled: the cup frame for many postures at once.

Drake's ``MultibodyPlant`` computes a pose per context, which costs microseconds per posture; predicting the
ball for a few hundred candidate movements of a few thousand steps each needs millions of postures, so this
module evaluates the same kinematic chain (read from ``models/generate_models.py``, the numbers the SDF is
written from) for any leading shape of postures. ``tests/sim/test_kinematics.py`` checks it against the plant.

Every joint frame of the model is aligned with the world at q = 0 (links hang along -z), so each joint is a
translation in its parent followed by a rotation about a fixed unit axis.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from balero.models import generate_models as _models

_TORSO_IN_WORLD = np.array([0.0, -0.19, _models.SHOULDER_HEIGHT - 0.25])
_JOINT_OFFSETS = np.array([j[4] for j in _models.JOINTS], dtype=float)   # (7, 3) in the parent frame
_JOINT_AXES = np.array([j[3] for j in _models.JOINTS], dtype=float)      # (7, 3) unit axes
_CUP_IN_HAND = np.array(_models.CUP_IN_HAND_XYZ, dtype=float)
# The cup link is rotated by +90 deg about the hand's y axis: its +z (the cup axis) is the hand's +x.
_R_HAND_CUP = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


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
    flat = np.ascontiguousarray(q.reshape(-1, 7))
    position, axis = np.empty((len(flat), 3)), np.empty((len(flat), 3))
    _chain(flat, _TORSO_IN_WORLD, _JOINT_OFFSETS, _JOINT_AXES, _CUP_IN_HAND, _R_HAND_CUP[:, 2].copy(), position, axis)
    return position.reshape(q.shape[:-1] + (3,)), axis.reshape(q.shape[:-1] + (3,))


@numba.njit(cache=True)
def _chain(q, torso, offsets, axes, cup_in_hand, cup_axis, position, axis):  # pragma: no cover
    """Walks the chain for each posture q[i] (7,), writing the cup's origin and axis into ``position[i]`` and
    ``axis[i]``. Compiled (numba): a posture is ~400 flops, and the re-planner and conditioning ask for thousands
    of postures per call, where NumPy's stacked 3 x 3 products cost microseconds each.

    Each joint: p += R offset_j, then R = R R_j with R_j the rotation by q_j about the unit axis a_j
    (Rodrigues: R_j = cos q_j I + sin q_j [a_j]x + (1 - cos q_j) a_j a_j^T).
    """
    R = np.empty((3, 3))
    Rj = np.empty((3, 3))
    out = np.empty((3, 3))
    for i in range(q.shape[0]):
        R[:] = 0.0
        R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        p0, p1, p2 = torso[0], torso[1], torso[2]
        for j in range(7):
            o = offsets[j]
            p0 += R[0, 0] * o[0] + R[0, 1] * o[1] + R[0, 2] * o[2]
            p1 += R[1, 0] * o[0] + R[1, 1] * o[1] + R[1, 2] * o[2]
            p2 += R[2, 0] * o[0] + R[2, 1] * o[1] + R[2, 2] * o[2]
            a0, a1, a2 = axes[j, 0], axes[j, 1], axes[j, 2]
            c, s = math.cos(q[i, j]), math.sin(q[i, j])
            t = 1.0 - c
            Rj[0, 0], Rj[0, 1], Rj[0, 2] = c + t * a0 * a0, t * a0 * a1 - s * a2, t * a0 * a2 + s * a1
            Rj[1, 0], Rj[1, 1], Rj[1, 2] = t * a1 * a0 + s * a2, c + t * a1 * a1, t * a1 * a2 - s * a0
            Rj[2, 0], Rj[2, 1], Rj[2, 2] = t * a2 * a0 - s * a1, t * a2 * a1 + s * a0, c + t * a2 * a2
            for r in range(3):
                for k in range(3):
                    out[r, k] = R[r, 0] * Rj[0, k] + R[r, 1] * Rj[1, k] + R[r, 2] * Rj[2, k]
            R[:] = out
        h = cup_in_hand
        position[i, 0] = p0 + R[0, 0] * h[0] + R[0, 1] * h[1] + R[0, 2] * h[2]
        position[i, 1] = p1 + R[1, 0] * h[0] + R[1, 1] * h[1] + R[1, 2] * h[2]
        position[i, 2] = p2 + R[2, 0] * h[0] + R[2, 1] * h[1] + R[2, 2] * h[2]
        for r in range(3):
            axis[i, r] = R[r, 0] * cup_axis[0] + R[r, 1] * cup_axis[1] + R[r, 2] * cup_axis[2]
