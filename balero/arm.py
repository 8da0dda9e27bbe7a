"""The arm's fixed facts: its joints' names and order, position and speed limits, observed columns.

Read once from the one source of the numbers, ``models/generate_models.py`` (which writes the SDF Drake loads),
so that what plans, checks or labels joint angles agrees with the simulated arm. Drake-free: a library, a
recording or a conditioning search can use them without pydrake (``balero.sim.config`` re-exports them).
"""

from __future__ import annotations

import numpy as np

from balero.models import generate_models as _models

JOINT_NAMES: tuple[str, ...] = _models.JOINT_NAMES
"""The arm's 7 joints in SARCOS/SL order: shoulder flexion-extension, shoulder abduction-adduction, humeral
rotation, elbow flexion, wrist pronation-supination, wrist flexion-extension, wrist radial-ulnar deviation."""
N_JOINTS = len(JOINT_NAMES)

POSITION_LOWER_LIMITS = np.radians([j[5] + _models.LIMIT_MARGIN_DEG for j in _models.JOINTS])
"""Joint lower limits (rad), shape (7,): the clinical ranges narrowed by ``LIMIT_MARGIN_DEG``."""
POSITION_UPPER_LIMITS = np.radians([j[6] - _models.LIMIT_MARGIN_DEG for j in _models.JOINTS])
"""Joint upper limits (rad), shape (7,)."""
VELOCITY_LIMITS = np.array([j[7] for j in _models.JOINTS])
"""Joint speed limits (rad/s), shape (7,); symmetric. Not enforced by the plant: a limit for planners (IK)."""
TORQUE_LIMITS = np.array([j[8] for j in _models.JOINTS])
"""Joint torque limits (N m), shape (7,); symmetric; the diagram saturates the commanded torque to them."""
for _a in (POSITION_LOWER_LIMITS, POSITION_UPPER_LIMITS, VELOCITY_LIMITS, TORQUE_LIMITS):
    _a.setflags(write=False)

OBS_NAMES: tuple[str, ...] = tuple(f"q_{j}" for j in JOINT_NAMES) + tuple(f"v_{j}" for j in JOINT_NAMES)
"""Names of the 14 observed dimensions the arm executes: 7 joint angles (rad) then 7 joint velocities (rad/s)."""
