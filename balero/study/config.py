"""The study's settings (:class:`StudyConfig`), the demonstrations it reads, and the folder it writes."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from balero.library import is_library
from balero.paths import check_writable_folder


OUTPUT_MARKER = ".balero-output"
"""The file ``balero run`` leaves in its output folder, so that a later run may write there again."""


def _is_balero_output(out: Path) -> bool:
    """The marker, or (outputs written before the marker existed) a balero library in ``out/library``."""
    return (out / OUTPUT_MARKER).is_file() or is_library(out / "library")


def check_output_folder(out) -> Path:
    """Refuse an output folder of ``balero run`` that holds anything but an earlier balero output.

    Args:
        out: the output folder; it may not exist yet.

    Returns:
        ``out`` as a Path.

    Raises:
        ValueError: ``out`` is a file, a non-empty folder that is not a balero output (neither ``OUTPUT_MARKER``
            nor a library in ``out/library``), or cannot be written.
    """
    out = Path(out)
    if os.path.lexists(out):
        if not out.is_dir():
            raise ValueError(f"--out {out} exists and is not a folder; balero run writes a folder of results")
        if any(out.iterdir()) and not _is_balero_output(out):
            raise ValueError(f"refusing to write into {out}: it is a non-empty folder that is not a balero output "
                             f"(no {OUTPUT_MARKER} file); choose a new or empty folder")
        check_writable_folder(out)
    else:
        check_writable_folder(out.parent)
    return out


@dataclass
class StudyConfig:
    """Settings of one study run; the defaults reproduce the paper's set-up.

    Attributes:
        data: dataset file (balero.demos format); None uses the shipped default dataset.
        out: output directory (library, report, figures, replays).
        hidden_dim: hidden dimension H of every LGSSM (the paper: 35).
        n_components: initial component counts to restart from (the paper: 20..50).
        n_init: restarts (seeds) per initial component count.
        max_iter: VB iterations per restart in the template-selection phase (the learner then refines the
            templates' mu_t for its ``mu_refine_iter`` rounds). The bound's relative change plateaus near 1e-5
            (ARD precisions keep creeping), so a fixed budget is the practical stop.
        tol: relative convergence tolerance on the lower bound.
        n_rollouts: generated movements per template, each executed with and without correction (this many
            catch-conditioned ones and this many sampled the paper's way).
        catch_conditioning: condition the executed movements on a catch predicted by the internal forward model
            (``balero.conditioning``); False executes only the paper's plain samples.
        conditioning: keyword arguments for ``balero.conditioning.ConditioningConfig``.
        replanning: also execute every catch-conditioned movement re-planned from the ball it sees
            (``balero.replanning``), beside open loop on the same draws, in the worlds of
            ``balero.study.replanning.WORLDS`` and without the correction, and as many of the paper's samples
            re-planned (only with ``catch_conditioning``).
        replan: keyword arguments for ``balero.replanning.ReplanConfig``.
        n_member_replays: member recordings per template replayed on the arm (diagnosis).
        lead_in: the arm holds a movement's first posture this long before the movement starts (s). The
            recordings begin only 0.1-0.3 s before movement onset; started from rest that late, the hanging ball
            has not settled and replays of member recordings miss (4/12 caught), while with the demonstrations'
            own hold before the window (about 0.5 s) they all catch (12/12).
        seed: master seed; every random choice of the study derives from it.
        library: an already learned library directory to execute and score instead of learning one.
        jobs: worker processes for restarts and rollouts.
        replays: write one Meshcat HTML replay per template.
        learner: which of ``balero.learn.LEARNERS`` to fit: ``"time"`` (the default: time-indexed templates, the
            full likelihood, mu_t = 0 while templates are chosen), ``"paper"`` ([CKP08]'s model) or ``"phase"``
            (phase-indexed templates with duration laws, coarsened; docs/math.md §15).
        learner_options: extra keyword arguments for BayesianLGSSMMixture (over the learner's settings).
        recordings: for plain recording files at ``data``, the keyword arguments of
            ``balero.recordings.load_recordings`` (columns, sample_rate, estimate_velocities).
        progress: show progress bars.
    """

    data: str | None = None
    out: str = "balero-out"
    hidden_dim: int = 35
    n_components: tuple[int, ...] = (20, 30, 40, 50)
    n_init: int = 1
    max_iter: int = 150
    tol: float = 1e-6
    n_rollouts: int = 10
    catch_conditioning: bool = True
    conditioning: dict = field(default_factory=dict)
    replanning: bool = True
    replan: dict = field(default_factory=dict)
    n_member_replays: int = 2
    lead_in: float = 0.5
    seed: int = 0
    jobs: int = 2
    library: str | None = None
    replays: bool = True
    learner: str = "time"
    learner_options: dict = field(default_factory=dict)
    recordings: dict = field(default_factory=dict)
    progress: bool = True

    @classmethod
    def quick(cls, **overrides) -> "StudyConfig":
        """A first look in a few minutes: one restart, fewer iterations, fewer rollouts."""
        base = cls(hidden_dim=35, n_components=(20,), n_init=1, max_iter=40, tol=1e-5, n_rollouts=2,
                   n_member_replays=1, replays=True, learner_options={"mu_refine_iter": 20})
        return replace(base, **overrides)


# ------------------------------------------------------------------------------------------------ stages
def load_dataset(path=None, **recording_options):
    """The demonstrations: the shipped default when ``path`` is None, else balero's dataset file or plain
    recordings at ``path`` (``balero.recordings.load_training_data``, with ``recording_options``)."""
    from balero import demos
    from balero.recordings import load_training_data

    if path is None:
        if any(v not in (None, False) for v in recording_options.values()):
            raise ValueError("the shipped dataset is balero's own file: the plain-recording options apply to --data")
        return demos.load_default()
    return load_training_data(path, **recording_options)


@dataclass
class StudyData:
    """Plain recordings as the study uses them (``study_data``): what ``balero.demos.Demonstrations`` gives it.

    Attributes:
        sequences: N arrays (T_i, 14): the arm's 7 angles (rad) then 7 velocities (rad/s).
        labels: (N,) int labels, or None: then the study reports no agreement (ARI, NMI, confusion).
        style_names: the label names ([] without labels).
        sample_rate: (Hz).
        cup_paths: N arrays (T_i, 3): the cup's path (m, world) by the arm's forward kinematics of the angles.
    """

    sequences: list
    labels: np.ndarray | None
    style_names: list
    sample_rate: float
    cup_paths: list


def study_data(dataset):
    """The dataset as the study needs it: balero's dataset as it is; plain recordings when they hold the arm's
    14 columns in its order (the study executes every template on the arm), with cup paths computed from the
    angles.

    Raises:
        ValueError: plain recordings without the arm's columns, saying what is missing.
    """
    from balero.recordings import Recordings, missing_arm_columns

    if not isinstance(dataset, Recordings):
        return dataset
    problem = missing_arm_columns(dataset.columns)
    if problem:
        raise ValueError(f"the study executes templates on balero's arm: {problem}. Pick and order them with "
                         "--columns (and --estimate-velocities when the files hold only the 7 angles); "
                         "`balero learn` learns from any columns")
    from balero.sim.kinematics import cup_poses

    return StudyData(sequences=dataset.sequences, labels=dataset.labels, style_names=list(dataset.label_names),
                     sample_rate=dataset.sample_rate, cup_paths=[cup_poses(s[:, :7])[0] for s in dataset.sequences])
