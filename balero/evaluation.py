"""Scoring a learned library against what is known about the data (numpy, scikit-learn, dtaidistance).

Three questions, each a pure function:
    * clustering: does the library's partition of the demonstrations agree with the presenter's style labels?
      (ARI, NMI, purity, a confusion table; labels are used only here, never by the learner)
    * recognition: are movements generated from template k recognised by the library as template k?
    * resemblance: is a generated movement closer (multivariate DTW) to its own template's members than to the
      members of any other template?
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.metrics import (
    adjusted_rand_score,
    completeness_score,
    confusion_matrix,
    homogeneity_score,
    normalized_mutual_info_score,
)


@dataclass
class ClusteringAgreement:
    """Agreement of predicted templates with true style labels.

    Attributes:
        ari: adjusted Rand index (1 = identical partitions, ~0 = chance).
        nmi: normalised mutual information (arithmetic normalisation, in [0, 1]).
        purity: fraction of sequences whose template's majority style is their own style (splitting a style keeps
            it at 1: read it with ``completeness``).
        homogeneity: 1 when every template holds one style (in [0, 1]).
        completeness: 1 when every style is one template (in [0, 1]).
        n_templates: number of distinct predicted templates.
        n_styles: number of distinct true styles.
        confusion: (n_styles, n_templates) counts; row = true style, column = template.
        style_of_template: (n_templates,) the majority style of each template.
    """

    ari: float
    nmi: float
    purity: float
    n_templates: int
    n_styles: int
    confusion: np.ndarray
    style_of_template: np.ndarray
    homogeneity: float
    completeness: float

    def table(self, style_names=None) -> str:
        """The confusion table as Markdown (rows: styles, columns: templates)."""
        n_styles, n_templates = self.confusion.shape
        names = list(style_names) if style_names is not None else [f"style {s}" for s in range(n_styles)]
        head = "| style | " + " | ".join(f"T{k}" for k in range(n_templates)) + " |"
        rule = "|---|" + "---|" * n_templates
        rows = [f"| {names[s]} | " + " | ".join(str(int(c)) if c else "." for c in self.confusion[s]) + " |"
                for s in range(n_styles)]
        return "\n".join([head, rule, *rows])


def clustering_agreement(true_labels, predicted) -> ClusteringAgreement:
    """Compare a predicted partition with true labels.

    Args:
        true_labels: (n_sequences,) int style labels.
        predicted: (n_sequences,) int template indices (0..n_templates-1, all used or not).

    Returns:
        ClusteringAgreement.

    Raises:
        ValueError: lengths differ or are empty.
    """
    true_labels = np.asarray(true_labels).astype(int).ravel()
    predicted = np.asarray(predicted).astype(int).ravel()
    if true_labels.size == 0 or true_labels.shape != predicted.shape:
        raise ValueError(f"need two equally long, non-empty label arrays, got {true_labels.size} true labels and "
                         f"{predicted.size} predictions")
    n_styles = int(true_labels.max()) + 1
    n_columns = int(predicted.max()) + 1
    confusion = confusion_matrix(true_labels, predicted, labels=np.arange(max(n_styles, n_columns)))
    confusion = confusion[:n_styles, :n_columns]
    style_of_template = confusion.argmax(axis=0)
    purity = confusion.max(axis=0).sum() / true_labels.size
    return ClusteringAgreement(
        ari=float(adjusted_rand_score(true_labels, predicted)),
        nmi=float(normalized_mutual_info_score(true_labels, predicted)),
        purity=float(purity),
        n_templates=int(np.unique(predicted).size),
        n_styles=int(np.unique(true_labels).size),
        confusion=confusion,
        style_of_template=style_of_template,
        homogeneity=float(homogeneity_score(true_labels, predicted)),
        completeness=float(completeness_score(true_labels, predicted)),
    )


def recognition_rate(model, generated, template: int) -> float:
    """Fraction of generated movements that ``model.predict`` assigns to ``template``.

    Args:
        model: a fitted estimator with ``predict``.
        generated: (n_samples, n_timesteps, obs_dim) array or list of (T_i, obs_dim) arrays.
        template: the template they were generated from.
    """
    labels = np.asarray(model.predict(generated))
    return float(np.mean(labels == template)) if labels.size else float("nan")


def dtw_distance_matrix(queries, references, *, scale, stride=10, window=0.1) -> np.ndarray:
    """Multivariate DTW distances between two sets of sequences.

    Sequences are standardised per dimension by ``scale`` and subsampled by ``stride`` (10 -> 20 Hz at
    200 Hz; balero movements are slow compared with 20 Hz), then compared with a Sakoe-Chiba band of
    ``window`` times the longer length.

    Args:
        queries: list of (T_i, D) arrays.
        references: list of (T_j, D) arrays.
        scale: (D,) per-dimension scale (e.g. the standard deviation of the recordings).
        stride: subsampling step (in samples).
        window: band half-width as a fraction of the longer sequence.

    Returns:
        (len(queries), len(references)) distances.
    """
    from dtaidistance import dtw_ndim

    scale = np.where(np.asarray(scale, float) > 0, np.asarray(scale, float), 1.0)

    def prep(x):
        return np.ascontiguousarray(np.asarray(x, float)[::stride] / scale)

    qs = [prep(q) for q in queries]
    rs = [prep(r) for r in references]
    out = np.empty((len(qs), len(rs)))
    for i, q in enumerate(qs):
        for j, r in enumerate(rs):
            band = max(2, int(np.ceil(window * max(len(q), len(r)))) + abs(len(q) - len(r)))
            out[i, j] = dtw_ndim.distance_fast(q, r, window=band)
    return out


@dataclass
class Resemblance:
    """How much generated movements of one template look like its members.

    Attributes:
        to_own: (n_generated,) DTW distance of each generated movement to its nearest own member.
        to_other: (n_generated,) DTW distance to the nearest member of any other template.
        nearest_is_own: fraction of generated movements whose nearest demonstration is an own member.
    """

    to_own: np.ndarray
    to_other: np.ndarray
    nearest_is_own: float


def resemblance(generated, demos, demo_templates, template: int, *, scale, stride=10) -> Resemblance:
    """DTW resemblance of movements generated from ``template`` to the demonstrations.

    Args:
        generated: list of (T, D) generated movements.
        demos: list of (T_i, D) demonstrations.
        demo_templates: (n_demos,) the template of each demonstration.
        template: the template the movements were generated from.
        scale: (D,) per-dimension scale used before DTW.
        stride: subsampling step.
    """
    demo_templates = np.asarray(demo_templates)
    own = np.flatnonzero(demo_templates == template)
    other = np.flatnonzero(demo_templates != template)
    if own.size == 0:
        raise ValueError(f"template {template} has no member demonstrations to compare with")
    d = dtw_distance_matrix(generated, demos, scale=scale, stride=stride)
    to_own = d[:, own].min(axis=1)
    to_other = d[:, other].min(axis=1) if other.size else np.full(len(generated), np.inf)
    return Resemblance(to_own=to_own, to_other=to_other, nearest_is_own=float(np.mean(to_own <= to_other)))


@dataclass
class Spread:
    """How much a template's movements vary, in joint angles (rad, RMS over the 7 angles and the common length).

    Attributes:
        samples: of the sampled movements about the template's noise-free mean.
        members: of the member demonstrations about their own average (aligned at their start).
        mean_to_member_average: of the template's mean about the members' average.
    """

    samples: float
    members: float
    mean_to_member_average: float


def spread(generated, mean, members, n_angles: int = 7) -> Spread:
    """Compares the spread of `generated` movements (list of (T, D)) about `mean` ((T, D)) with that of
    `members` (list of (T_i, D), at least one) about their average, over the first ``n_angles`` columns.

    Why: a template that reproduces its members' variability can still miss the ball if the members' variations
    were coordinated (each adapted its catch to its own swing) and the model's are not; if the samples spread
    far more than the members, the model's noise is too large instead.
    """
    if not members:
        raise ValueError("spread needs at least one member demonstration")
    length = min(len(mean), min(len(m) for m in members), min(len(g) for g in generated))
    g = np.stack([np.asarray(x)[:length, :n_angles] for x in generated])
    m = np.stack([np.asarray(x)[:length, :n_angles] for x in members])
    mu = np.asarray(mean)[:length, :n_angles]
    average = m.mean(axis=0)
    rms = lambda d: float(np.sqrt(np.mean(d ** 2)))  # noqa: E731
    return Spread(samples=rms(g - mu), members=rms(m - average), mean_to_member_average=rms(mu - average))
