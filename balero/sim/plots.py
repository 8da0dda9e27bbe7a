"""A picture of one episode: cup and ball heights, string length, tracking error and torque use over time."""

from __future__ import annotations

import numpy as np

from balero.sim.config import CUP_WALL, JOINT_NAMES, TORQUE_LIMITS


def plot_episode(result, *, title: str | None = None):
    """Plots a recorded episode (``simulate_episode(..., record=True)``).

    Panels: (1) heights of the cup frame and the ball centre (m), with the catch time; (2) the anchor-to-ball
    distance (m) against the string length, so slack phases show; (3) |q_desired - q| per joint (rad);
    (4) |commanded torque| / torque limit per joint, with the correction's share.

    Args:
        result: an EpisodeResult with ``trajectories``.
        title: figure title; default a one-line summary.

    Returns:
        The matplotlib Figure.

    Raises:
        ValueError: if the episode was not recorded.
    """
    import matplotlib.pyplot as plt

    traj = result.trajectories
    if traj is None:
        raise ValueError("the episode has no records: run simulate_episode(..., record=True)")
    t = traj.times
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
    axes[0].plot(t, traj.p_cup[:, 2], label="cup (inner bottom)")
    axes[0].plot(t, traj.p_ball[:, 2], label="ball centre")
    axes[0].set_ylabel("height (m)")
    p_anchor = traj.p_cup + traj.R_cup @ np.array([0.0, 0.0, -CUP_WALL])
    axes[1].plot(t, np.linalg.norm(traj.p_ball - p_anchor, axis=1), color="k")
    axes[1].set_ylabel("anchor-ball (m)")
    error = np.abs(traj.q_desired - traj.q)
    use = np.abs(traj.commanded_torque) / TORQUE_LIMITS
    for j, name in enumerate(JOINT_NAMES):
        axes[2].plot(t, error[:, j], label=name)
        axes[3].plot(t, use[:, j], label=name)
    axes[3].plot(t, np.abs(traj.correction_torque).max(axis=1) / TORQUE_LIMITS.min(), "k:",
                 label="correction (max, / smallest limit)")
    axes[3].axhline(1.0, color="r", lw=0.8)
    axes[2].set_ylabel("tracking error (rad)")
    axes[3].set_ylabel("|torque| / limit")
    axes[3].set_xlabel("time (s)")
    axes[2].legend(ncol=7, fontsize="x-small")
    axes[3].legend(ncol=4, fontsize="x-small")
    axes[0].legend(fontsize="small")
    if result.caught:
        for ax in axes:
            ax.axvline(result.catch_time, color="g", ls="--", lw=0.8)
    fig.suptitle(title or (f"{'caught at %.2f s' % result.catch_time if result.caught else 'no catch'}; "
                           f"min ball-cup distance {result.min_ball_cup_distance * 100:.1f} cm; "
                           f"stop: {result.stop_reason}"))
    return fig
