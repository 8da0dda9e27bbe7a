"""Figures of a demonstrations dataset (matplotlib, headless-safe).

* :func:`plot_cup_paths`: the cup paths of every style in 3-D, one panel per style, like the paper's Fig. 2.
* :func:`plot_trials`: joint angles and estimated velocities of two trials of one style, like Fig. 3a.
"""

from __future__ import annotations

import os

import numpy as np

from balero.demos.dataset import Demonstrations


def _pyplot():
    import matplotlib

    if not os.environ.get("DISPLAY") and matplotlib.get_backend().lower() not in ("agg", "pdf", "svg"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_cup_paths(data: Demonstrations, max_per_style: int = 12, path: str | None = None):
    """Cup paths per style in 3-D (x forward, y sideways, z up; metres, relative to each trial's start).

    Args:
        data: the dataset.
        max_per_style: at most this many trials drawn per style, default 12.
        path: save the figure there (png/pdf/svg) if given.

    Returns:
        The matplotlib Figure.
    """
    plt = _pyplot()
    n = data.n_styles
    cols = 3
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(4.2 * cols, 3.8 * rows))
    for k in range(n):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        idx = np.flatnonzero(data.labels == k)[:max_per_style]
        for i in idx:
            p = data.cup_paths[i] - data.cup_paths[i][0]
            ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8)
            ax.scatter(*p[0], s=6, c="k")
        ax.set_title(f"{data.style_names[k]} (n={np.sum(data.labels == k)})", fontsize=9)
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.set_xlim(-0.45, 0.45)
        ax.set_ylim(-0.45, 0.45)
        ax.set_zlim(-0.45, 0.65)
    fig.suptitle("Cup paths per style (relative to the start)")
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=110)
    return fig


def plot_trials(data: Demonstrations, label: int = 0, trials: tuple[int, int] | None = None,
                path: str | None = None):
    """Joint angles (top) and estimated velocities (bottom) of two trials of a style, against time.

    Args:
        data: the dataset.
        label: the style (used when `trials` is None: its first two trials), default 0.
        trials: two trial indices to draw.
        path: save the figure there if given.

    Returns:
        The matplotlib Figure.

    Raises:
        ValueError: if the style has fewer than two trials.
    """
    plt = _pyplot()
    if trials is None:
        idx = np.flatnonzero(data.labels == label)
        if idx.size < 2:
            raise ValueError(f"style {label} has {idx.size} trials, need 2")
        trials = (int(idx[0]), int(idx[1]))
    from balero.sim import JOINT_NAMES

    fig, axes = plt.subplots(2, 7, figsize=(18, 5), sharex=True)
    for j in range(7):
        for n, style in zip(trials, ("-", "--")):
            seq = data.sequences[n]
            t = np.arange(len(seq)) / data.sample_rate
            axes[0, j].plot(t, np.degrees(seq[:, j]), style, lw=0.9, label=f"trial {n}")
            axes[1, j].plot(t, seq[:, 7 + j], style, lw=0.9)
        axes[0, j].set_title(JOINT_NAMES[j])
        axes[1, j].set_xlabel("t (s)")
    axes[0, 0].set_ylabel("angle (deg)")
    axes[1, 0].set_ylabel("velocity (rad/s)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Two trials of {data.style_names[data.labels[trials[0]]]}")
    fig.tight_layout()
    if path:
        fig.savefig(path, dpi=110)
    return fig


def write_figures(data: Demonstrations, directory: str) -> list[str]:
    """Writes ``cup_paths.png`` and ``trials_<style>.png`` for each style with two trials; returns the paths."""
    os.makedirs(directory, exist_ok=True)
    plt = _pyplot()
    out = [os.path.join(directory, "cup_paths.png")]
    plt.close(plot_cup_paths(data, path=out[0]))
    for k in range(data.n_styles):
        if np.sum(data.labels == k) >= 2:
            p = os.path.join(directory, f"trials_C{k + 1}.png")
            plt.close(plot_trials(data, label=k, path=p))
            out.append(p)
    return out
