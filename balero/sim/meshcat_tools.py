"""Meshcat helpers: the string drawn between the anchor and the ball, the camera framing the scene, and
standalone HTML replays with a caption."""

from __future__ import annotations

import html as _html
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

CAMERA_TARGET = np.array([0.25, 0.05, 1.12])
"""Where the camera looks (m, world): between the shoulder (0, 0, 1.4) and the hanging ball (z 0.69 m at rest);
in a catch the cup moves within x 0.35-0.47 m, z 1.10-1.44 m and the ball rises to about z 1.5 m."""
CAMERA_POSITION = np.array([0.95, 1.05, 1.4])
"""Where the camera sits (m, world): on the arm's side of the torso (+y; from -y the torso hides the arm),
ahead of it, 1.25 m from the target, so that Meshcat's 75-degree view (1.9 m high there) holds the torso, the
arm, the cup, the string and the ball with room for the swing, which is seen at about 45 degrees rather than
edge-on."""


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


def frame_scene(meshcat: Meshcat) -> None:
    """Points Meshcat's camera at the arm, cup, string and ball (``CAMERA_POSITION`` -> ``CAMERA_TARGET``).

    Meshcat's default camera sits far off and shows the arm as a speck; a saved replay keeps the camera pose
    set here (``StaticHtml`` embeds it). The viewer can still orbit and zoom.
    """
    meshcat.SetCameraPose(CAMERA_POSITION, CAMERA_TARGET)


_CAPTION_BEGIN = "<!-- balero-caption -->"
_CAPTION_END = "<!-- /balero-caption -->"
_HOW_TO_PLAY = ("The replay plays once on opening. Play it again with the Replay button, or under Open Controls "
                "&gt; Animations &gt; default (play, pause, reset, time). Drag to orbit, scroll to zoom.")


def replay_caption(result, *, template=None, generation=None, recognition=None) -> str:
    """A one-line caption of an episode for its replay page.

    Args:
        result: the episode's ``EpisodeResult`` (or any object with ``caught``, ``catch_time`` and
            ``correction_active_time``).
        template: the template index the movement came from, if any.
        generation: how the movement was made, e.g. "catch-conditioned sample", "sampled", "noise-free mean".
        recognition: the recognised template as the movement unfolds
            (``balero.sim.recognizer_system.recognition_caption``), appended if given.

    Returns:
        e.g. "template 3, catch-conditioned sample: CAUGHT at 1.76 s; correction active 0.13 s".
    """
    what = ", ".join(part for part in (None if template is None else f"template {int(template)}", generation) if part)
    outcome = f"CAUGHT at {result.catch_time:.2f} s" if result.caught else "missed"
    line = f"{what + ': ' if what else ''}{outcome}; correction active {result.correction_active_time:.2f} s"
    return line + (f"; {recognition}" if recognition else "")


def _caption_block(caption: str | None) -> str:
    text = f'<div style="font-weight:bold">{_html.escape(caption)}</div>' if caption else ""
    # viewer.animator is meshcat's Animator: reset() rewinds to t = 0, play() starts the clock.
    return (f'{_CAPTION_BEGIN}<div id="balero-caption" style="position:fixed;left:12px;top:12px;max-width:46vw;'
            f'padding:8px 12px;background:rgba(255,255,255,0.85);border-radius:6px;font:14px sans-serif;'
            f'color:#111;z-index:10">{text}<div style="margin-top:4px">{_HOW_TO_PLAY}</div>'
            f'<button onclick="viewer.animator.reset(); viewer.animator.play();" style="margin-top:6px">Replay'
            f'</button></div>{_CAPTION_END}')


def with_caption(page: str, caption: str | None) -> str:
    """The replay page ``page`` with its caption overlay set to ``caption`` (replacing any earlier one).

    Raises:
        ValueError: if ``page`` has no ``</body>`` to put the overlay before (not a Meshcat page).
    """
    start, end = page.find(_CAPTION_BEGIN), page.find(_CAPTION_END)
    if start >= 0 and end > start:
        return page[:start] + _caption_block(caption) + page[end + len(_CAPTION_END):]
    body_end = page.rfind("</body>")
    if body_end < 0:
        raise ValueError("not a Meshcat replay page: no </body>")
    return page[:body_end] + _caption_block(caption) + "\n" + page[body_end:]


def write_html(meshcat: Meshcat, path, caption: str | None = None) -> Path:
    """Writes Meshcat's scene, with its published recording, as one standalone HTML file (atomically).

    The page opens with the camera on the scene (``frame_scene``), plays the recording once, and carries an
    overlay with ``caption`` (if given), how to replay, and a Replay button.

    Args:
        meshcat: the Meshcat (after ``MeshcatVisualizer.PublishRecording()``).
        path: the file to write.
        caption: a line about the episode (``replay_caption``); None for none.

    Returns:
        The path written.
    """
    path = check_replay_target(path)
    frame_scene(meshcat)
    page = with_caption(meshcat.StaticHtml(), caption)
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(page)
    return path


def check_replay_target(path) -> Path:
    """Refuses to write a replay over anything but an earlier balero replay (balero never replaces a file it did
    not write): call it before the episode, so that no simulation is lost.

    Raises:
        ValueError: ``path`` is a folder, or a file without balero's replay caption marker.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder; give the replay a file name (FILE.html)")
    if path.exists():
        with open(path, "rb") as fh:
            head = fh.read()
        if _CAPTION_BEGIN.encode() not in head:
            raise ValueError(f"{path} exists and is not a balero replay; balero does not replace a file it did not "
                             "write (choose another name or remove it)")
    return path


def set_caption(path, caption: str | None) -> Path:
    """Replaces the caption of the replay page at ``path`` (written by ``write_html``), atomically."""
    path = Path(path)
    page = with_caption(path.read_text(encoding="utf-8"), caption)
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(page)
    return path
