"""Meshcat helpers: the string drawn between the anchor and the ball, and standalone HTML replays."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, LeafSystem

from balero.atomic import atomic_write
from balero.sim.config import ANCHOR_FRAME_NAME

STRING_PATH = "/balero/string"
"""Meshcat path of the drawn string."""


def _segment_pose(p_WA: np.ndarray, p_WB: np.ndarray) -> tuple[RigidTransform, float]:
    """Pose of a unit-length z-cylinder centred between A and B and pointing from A to B, and |AB| (m)."""
    d = p_WB - p_WA
    length = float(np.linalg.norm(d))
    z = d / length if length > 1e-9 else np.array([0.0, 0.0, -1.0])
    return RigidTransform(RotationMatrix.MakeFromOneVector(z, 2), 0.5 * (p_WA + p_WB)), length


class StringVisualizer(LeafSystem):
    """Draws the string in Meshcat as a thin cylinder from the anchor to the ball centre (live and in recordings).

    The model has no string geometry (the string is a joint); this draws a straight segment whose length follows
    the anchor-ball distance, so a slack string shows as shorter than L.

    .. pydrake_system::

        name: StringVisualizer
        input_ports:
        - plant_state
        - ball_position

    Args:
        meshcat: the Meshcat to draw in.
        control_plant: the arm + cup plant (``MakeControlPlant``), for the anchor's pose.
        publish_period: drawing period (s). Default 1/64 (MeshcatVisualizer's default).
    """

    def __init__(self, meshcat: Meshcat, control_plant: MultibodyPlant, publish_period: float = 1.0 / 64.0):
        super().__init__()
        self._meshcat = meshcat
        self._plant = control_plant
        self._plant_context = control_plant.CreateDefaultContext()  # scratch, for kinematics only
        self._anchor = control_plant.GetFrameByName(ANCHOR_FRAME_NAME)
        self._state_input = self.DeclareVectorInputPort("plant_state", 14)
        self._ball_input = self.DeclareVectorInputPort("ball_position", 3)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._draw)
        self.DeclareForcedPublishEvent(self._draw)
        meshcat.SetObject(STRING_PATH + "/segment", Cylinder(0.0015, 1.0), Rgba(0.15, 0.15, 0.15, 1.0))

    def _draw(self, context: Context) -> None:
        self._plant.SetPositions(self._plant_context, self._state_input.Eval(context)[:7])
        p_WA = self._anchor.CalcPoseInWorld(self._plant_context).translation()
        X, length = _segment_pose(p_WA, self._ball_input.Eval(context))
        t = context.get_time()
        self._meshcat.SetTransform(STRING_PATH, X, time_in_recording=t)
        self._meshcat.SetProperty(STRING_PATH + "/segment", "scale", [1.0, 1.0, max(length, 1e-4)],
                                  time_in_recording=t)


def write_html(meshcat: Meshcat, path) -> Path:
    """Writes Meshcat's scene, with its published recording, as one standalone HTML file (atomically).

    Args:
        meshcat: the Meshcat (after ``MeshcatVisualizer.PublishRecording()``).
        path: the file to write.

    Returns:
        The path written.
    """
    path = Path(path)
    html = meshcat.StaticHtml()
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(html)
    return path
