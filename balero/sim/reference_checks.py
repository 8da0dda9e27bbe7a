"""Checks of a reference at the door of ``TemplateSource`` and ``simulate_episode``.

A reference the arm cannot follow otherwise fails deep inside Drake, with a message about the mass matrix or the
contact solver that blames the wrong thing, or asks for unbounded memory (times in milliseconds). These checks
refuse it first with an ``ImplausibleReferenceError`` (a ``ValueError``) that names the joint, the value and the bound.

The bounds:
    * angles within the arm model's joint limits (``balero.arm.POSITION_LOWER_LIMITS`` /
      ``POSITION_UPPER_LIMITS``, read from ``models/``) widened by ``LIMIT_MARGIN`` (0.1 rad), for the noise of
      recordings and of sampled templates (the shipped demonstrations pass their limits by up to 0.02 rad); a
      trajectory (given, or smoothed from samples) by ``TRAJECTORY_LIMIT_MARGIN`` (0.25 rad);
    * velocities finite and within ``SPEED_FACTOR`` (4) times the joint's speed limit (``VELOCITY_LIMITS``): faster
      than any human movement, slow enough for the plant;
    * times in seconds: ending by, and spanning at most, ``MAX_TIME`` (60 s; an episode lasts a few seconds),
      with samples ``MIN_SPACING`` (0.1 ms) to ``MAX_SPACING`` (0.5 s) apart.
"""

from __future__ import annotations

import numpy as np

from balero.arm import JOINT_NAMES, POSITION_LOWER_LIMITS, POSITION_UPPER_LIMITS, VELOCITY_LIMITS

class ImplausibleReferenceError(ValueError):
    """A well-formed reference that the arm cannot be asked to follow (limits, speeds, times)."""


LIMIT_MARGIN = 0.1
"""How far (rad) a reference may pass a joint limit of the arm model."""
SPEED_FACTOR = 4.0
"""A reference's joint speed may reach this multiple of the joint's speed limit (``VELOCITY_LIMITS``)."""
TRAJECTORY_LIMIT_MARGIN = 0.25
"""How far (rad) a reference *trajectory* may pass a joint limit: wider than ``LIMIT_MARGIN``, since the smoothing
spline may overshoot samples that passed their check (a fast presenter plan near the wrist limit overshoots it by
0.11 rad); still far below the 0.5 rad past a limit at which Drake's solver fails."""
MAX_TIME = 60.0
"""Latest end, and longest span, of a reference (s)."""
MIN_SPACING = 1e-4
"""Smallest time between two samples of a reference (s); the plant steps every 1 ms."""
MAX_SPACING = 0.5
"""Largest time between two samples of a reference (s)."""


def check_times(times: np.ndarray) -> None:
    """Refuse times that are not plausible seconds of an episode.

    Args:
        times: (T,) finite, strictly increasing sample times (s).

    Raises:
        ValueError: a span or an end beyond ``MAX_TIME`` (with a hint at the unit), or a spacing out of bounds.
    """
    t0, t1 = float(times[0]), float(times[-1])
    if t1 - t0 > MAX_TIME or t1 > MAX_TIME:
        hint = (" Are the times in milliseconds? Give them in seconds (times / 1000)."
                if (t1 - t0) / 1000 <= MAX_TIME else " Give the times in seconds from the episode's start.")
        raise ImplausibleReferenceError(
            f"reference times run from {t0:g} to {t1:g} s; a reference must end by, and span at most, "
            f"{MAX_TIME:g} s (an episode lasts a few seconds).{hint}")
    gaps = np.diff(times)
    i = int(np.argmin(gaps))
    if gaps[i] < MIN_SPACING:
        raise ImplausibleReferenceError(
            f"reference samples {i} and {i + 1} are {gaps[i]:.3g} s apart (at t = {times[i]:g} s); "
            f"samples must be at least {MIN_SPACING:g} s apart")
    i = int(np.argmax(gaps))
    if gaps[i] > MAX_SPACING:
        raise ImplausibleReferenceError(
            f"reference samples {i} and {i + 1} are {gaps[i]:.3g} s apart (at t = {times[i]:g} s); "
            f"samples must be at most {MAX_SPACING:g} s apart")


def check_angles(times: np.ndarray, q: np.ndarray, what: str = "reference", margin: float = LIMIT_MARGIN) -> None:
    """Refuse angles beyond the arm's joint limits plus ``margin``.

    Args:
        times: (T,) s. q: (T, 7) rad, finite.
        what: how the message names the reference.
        margin: how far past a limit is accepted (rad). Default ``LIMIT_MARGIN``.

    Raises:
        ValueError: naming the joint, the value, the time and the limit.
    """
    for limits, side, beyond in ((POSITION_LOWER_LIMITS, "lower", q < POSITION_LOWER_LIMITS - margin),
                                 (POSITION_UPPER_LIMITS, "upper", q > POSITION_UPPER_LIMITS + margin)):
        if beyond.any():
            t, j = np.argwhere(beyond)[0]
            raise ImplausibleReferenceError(
                f"{what}: joint {JOINT_NAMES[j]} (angle column {j}) is {q[t, j]:.4g} rad at "
                f"t = {times[t]:g} s, beyond its {side} limit {limits[j]:.4f} rad (by more than the "
                f"{margin:g} rad allowed; limits from the arm model, balero.sim.config)")


def check_velocities(times: np.ndarray, v: np.ndarray, what: str = "reference") -> None:
    """Refuse velocities that are not finite or exceed ``SPEED_FACTOR`` times the joint's speed limit.

    Args:
        times: (T,) s. v: (T, 7) rad/s.
        what: how the message names the velocities.

    Raises:
        ValueError: naming the joint, the value, the time and the bound.
    """
    bound = SPEED_FACTOR * VELOCITY_LIMITS
    bad = ~(np.abs(v) <= bound)
    if bad.any():
        t, j = np.argwhere(bad)[0]
        raise ImplausibleReferenceError(
            f"{what}: joint {JOINT_NAMES[j]} moves at {v[t, j]:.4g} rad/s at t = {times[t]:g} s; "
            f"the bound is {bound[j]:g} rad/s ({SPEED_FACTOR:g} x its speed limit "
            f"{VELOCITY_LIMITS[j]:g} rad/s)")


def check_trajectory(trajectory, velocity) -> None:
    """Check a 7x1 angle trajectory and its derivative at its breaks and between them.

    Args:
        trajectory: a pydrake Trajectory of the 7 angles (rad). velocity: its derivative (rad/s).

    Raises:
        ValueError: on implausible times, angles or velocities (see the module docstring).
    """
    t0, t1 = float(trajectory.start_time()), float(trajectory.end_time())
    if t1 - t0 > MAX_TIME or t1 > MAX_TIME:
        check_times(np.array([t0, t1]))  # raises with the message about units
    breaks = np.asarray(trajectory.get_segment_times()) if hasattr(trajectory, "get_segment_times") else None
    if breaks is None or breaks.size < 2:
        times = np.linspace(t0, t1, 201)
    else:
        times = np.sort(np.concatenate([breaks, 0.5 * (breaks[1:] + breaks[:-1])]))
    q = np.asarray(trajectory.vector_values(times)).T  # (n, 7)
    if not np.all(np.isfinite(q)):
        raise ValueError("reference trajectory has non-finite angles")
    check_angles(times, q, "reference trajectory", TRAJECTORY_LIMIT_MARGIN)
    check_velocities(times, np.asarray(velocity.vector_values(times)).T, "reference trajectory")
