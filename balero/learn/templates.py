"""Templates as groups of components: the merge tree over the bound's components and where to cut it.

The bound fits *components*: as many LGSSMs as the density of the recordings needs. Under a misspecified
component model it splits a movement along a continuous variation of its members, so the library's units, the
*templates*, are groups of components (docs/math.md §16). This module builds the groups; it is pure numpy.

Two groups G and G' are compared in two views, each scale-free:

- **dynamics**, :func:`dynamics_separation`: how much better each group explains its own members than the other
  does, the smaller direction, in nats per frame and per observed dimension (an empirical divergence rate between
  the templates' predictive laws). Responsibilities of long sequences are 0 or 1 and see nothing of it; the
  per-frame ratio still grades it. Between groups not both fitted to two or more recordings it is 0: a component
  fitted to one recording explains it better than anything else does, whatever it is.
- **movement**, :func:`movement_separation`: the RMS distance between the groups' mean movements on a common phase
  grid (members standardised per dimension and resampled to :data:`MOVEMENT_FRAMES` frames), in standard errors of
  that difference: the spread of every member around its own component's mean, pooled over all the components,
  times sqrt(1/n + 1/n') (:data:`MOVEMENT_SCALES`).

The bound's likelihood alone does not tell a movement split along a continuous variation from two movements
(docs/bound-analysis.md §2-§11): on the shipped demonstrations two halves of one style differ as much per frame as
two styles do, while their mean movements are a few standard errors apart against many; on BasicMotions'
activities the mean movements say little (random-phase oscillations) and the dynamics separate them.
So two groups are one template when they are close in *both* views: their *separation* is
max(dynamics / :data:`DYNAMICS_THRESHOLD`, movement / :data:`MOVEMENT_THRESHOLD`). The merge tree joins the least
separated pair first, recomputing the separations of the new group; the automatic cut (:func:`automatic_n_templates`)
stops before the first merge whose separation is at least 1. The two thresholds are chosen by leave-one-data-set-out
(``benchmarks/template_rule.py``; docs/bound-analysis.md §12).

Notation (docs/math.md): L (N, K) the per-sequence terms L_nk of the bound, ``frames`` (N,) the sequences' lengths
in the model, V the observed dimension, w (K,) the components' weights, ``labels`` (N,) each sequence's most
responsible component (its members). A group's log-likelihood of sequence n is that of the mixture of its
components by weight: logsumexp_{k in G} (L_nk + log w_k) - log sum_{k in G} w_k.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.special import logsumexp

DYNAMICS_THRESHOLD = 0.2239
"""Dynamics separation (nats per frame per observed dimension) at which two groups are two templates; chosen by
leave-one-data-set-out (``benchmarks/template_rule.py``, recomputed by ``tests/learn/test_templates.py``)."""

MOVEMENT_THRESHOLD = 3.1748
"""Movement separation (standard errors of the difference of the mean movements) at which two groups are two
templates; chosen with :data:`DYNAMICS_THRESHOLD`."""

MOVEMENT_FRAMES = 100
"""Frames of the phase grid on which mean movements are compared."""

MOVEMENT_SCALES = ("pooled", "pair", "spread")
"""How the movement view scales the distance of two mean movements (docs/math.md §16.1):

- ``"pooled"`` (the default): in standard errors, with the spread of the members around their own component's
  mean pooled over *all* the components. A group of two or three recordings estimates its own spread badly;
  the pooled spread has as many degrees of freedom as there are recordings, less the components.
- ``"pair"``: in standard errors, with the spread pooled over the two groups' members only (the earlier rule;
  docs/bound-analysis.md §14 compares the two by the procedure that fixes the constants).
- ``"spread"``: the pair's effect size, its sampling part removed (about 0 for two halves of one group).
"""


class MergeTree(NamedTuple):
    """The agglomerative merge tree over ``n_components`` components (leaves ``0..n_components-1``).

    Attributes:
        linkage: (n_components - 1, 4) in scipy's linkage convention: step i merges the nodes ``linkage[i, 0]`` and
            ``linkage[i, 1]`` (a leaf below n_components, else the node made at step ``id - n_components``) into node
            ``n_components + i``; ``linkage[i, 2]`` is its height (the running maximum of the separations, so that
            ``scipy.cluster.hierarchy.dendrogram`` draws it) and ``linkage[i, 3]`` its number of components.
        separations: (n_components - 1,) the separation of the pair merged at each step, as measured then
            (max of the two views over their thresholds; the automatic cut reads these).
        dynamics: (n_components - 1,) that pair's dynamics separation (nats per frame per dimension).
        movement: (n_components - 1,) that pair's movement separation (standard errors).
    """

    linkage: np.ndarray
    separations: np.ndarray
    dynamics: np.ndarray
    movement: np.ndarray

    @property
    def n_components(self) -> int:
        return int(self.linkage.shape[0]) + 1

    @property
    def grouped(self) -> bool:
        """Whether the tree was built from the components (False for :func:`identity_tree`: every component its
        own template, with no merge to cut)."""
        return bool(np.all(np.isfinite(self.separations)))

    def as_array(self) -> np.ndarray:
        """(n_components - 1, 7): the linkage then the three separations (the on-disk form)."""
        return np.column_stack([self.linkage, self.separations, self.dynamics, self.movement]).reshape(-1, 7)

    @classmethod
    def from_array(cls, arr) -> "MergeTree":
        arr = np.asarray(arr, float).reshape(-1, 7)
        return cls(linkage=arr[:, :4].copy(), separations=arr[:, 4].copy(), dynamics=arr[:, 5].copy(),
                   movement=arr[:, 6].copy())


def identity_tree(n_components: int) -> MergeTree:
    """A tree that keeps every component a template at its automatic cut (separations +inf): the bound's own
    templates, and what a model saved before templates existed loads with."""
    K = int(n_components)
    linkage = np.zeros((max(K - 1, 0), 4))
    node = 0
    for step in range(K - 1):  # join leaves one by one: 0+1, then (0,1)+2, ...
        linkage[step] = (node, step + 1, np.inf, step + 2)
        node = K + step
    inf = np.full(max(K - 1, 0), np.inf)
    return MergeTree(linkage=linkage, separations=inf, dynamics=inf.copy(), movement=inf.copy())


def group_loglik(L: np.ndarray, log_w: np.ndarray, components: np.ndarray) -> np.ndarray:
    """(N,) log-likelihood of every sequence under the mixture, by weight, of ``components``."""
    lw = log_w[components]
    return logsumexp(L[:, components] + lw, axis=1) - logsumexp(lw)


def dynamics_separation(s1: np.ndarray, s2: np.ndarray, in1: np.ndarray, in2: np.ndarray) -> float:
    """How much better each group explains its own members than the other does, the smaller of the two:
    min(mean over group 1's members of (s1 - s2), mean over group 2's of (s2 - s1)).

    The smaller direction, because a component fitted to few members (an unusual recording, or a small set)
    explains them far better than it explains anything else: the other group's members, badly explained by it,
    say nothing about whether its own members belong with them; its own members, explained nearly as well by the
    other group, do.

    Args:
        s1, s2: (N,) per-frame, per-dimension log-likelihoods of every sequence under each group.
        in1, in2: (N,) boolean masks of the groups' members.

    Returns:
        nats per frame per dimension; a group without members contributes no term (0.0 when neither has any).
    """
    terms = [float(np.mean(a[m] - b[m])) for a, b, m in ((s1, s2, in1), (s2, s1, in2)) if m.any()]
    return float(min(terms)) if terms else 0.0


def movement_summaries(shapes: np.ndarray, labels: np.ndarray, n_components: int):
    """(means (K, F), sums of squares (K,)): each component's members' mean movement and their summed squared
    deviations from it (0 for a component without members)."""
    means = np.zeros((n_components, shapes.shape[1]))
    ss = np.zeros(n_components)
    for k in range(n_components):
        x = shapes[labels == k]
        if x.shape[0]:
            means[k] = x.mean(0)
            ss[k] = float(np.sum((x - means[k]) ** 2))
    return means, ss


def movement_separation(mean1, mean2, spread: float) -> float:
    """RMS distance of two mean movements in units of ``spread`` (0 when they are the same)."""
    d = float(np.sqrt(np.mean((mean1 - mean2) ** 2)))
    return d / spread if spread > 0 else (0.0 if d == 0 else np.inf)


def merge_tree(L, frames, obs_dim, weights, labels, shapes, *, dynamics_threshold=DYNAMICS_THRESHOLD,
               movement_threshold=MOVEMENT_THRESHOLD, movement_scale="pooled") -> MergeTree:
    """Merge the components pairwise, least separated first, into one group.

    Args:
        L: (N, K) per-sequence log-likelihood terms of the components (the model's own L_nk).
        frames: (N,) each sequence's number of frames in the model.
        obs_dim: V, to express the dynamics separation per observed dimension.
        weights: (K,) the components' mixture weights (> 0).
        labels: (N,) each sequence's component (its most responsible one).
        shapes: (N, F) each sequence's movement on the common phase grid, flattened (:func:`movement_features`).
        dynamics_threshold, movement_threshold: the two views' thresholds (the separation's units).
        movement_scale: how the movement view is scaled, one of :data:`MOVEMENT_SCALES`.

    Returns:
        the :class:`MergeTree`. Ties are broken by the smaller node ids, so the tree is deterministic.
    """
    labels = np.asarray(labels)
    means, ss = movement_summaries(np.asarray(shapes, float), labels, np.asarray(L).shape[1])
    return merge_tree_from_summaries(L, frames, obs_dim, weights, labels, means, ss,
                                     dynamics_threshold=dynamics_threshold, movement_threshold=movement_threshold,
                                     movement_scale=movement_scale)


def merge_tree_from_summaries(L, frames, obs_dim, weights, labels, means, sums_of_squares, *,
                              dynamics_threshold=DYNAMICS_THRESHOLD,
                              movement_threshold=MOVEMENT_THRESHOLD, movement_scale="pooled") -> MergeTree:
    """:func:`merge_tree` from the components' mean movements (K, F) and their members' sums of squared deviations
    (K,) (:func:`movement_summaries`) instead of every sequence's movement: what ``benchmarks/template_rule.py``
    stores per data set. ``movement_scale``: one of :data:`MOVEMENT_SCALES`."""
    if movement_scale not in MOVEMENT_SCALES:
        raise ValueError(f"movement_scale must be one of {MOVEMENT_SCALES}, got {movement_scale!r}")
    L = np.asarray(L, float)
    N, K = L.shape
    log_w = np.log(np.asarray(weights, float))
    per_frame = 1.0 / (np.asarray(frames, float) * float(obs_dim))
    labels = np.asarray(labels)
    means = np.asarray(means, float)
    F = means.shape[1]
    counts = np.bincount(labels, minlength=K).astype(float)
    ss0 = np.asarray(sums_of_squares, float)
    # the spread of all the members around their own component's mean, pooled over the components: the movement
    # view's scale (with no component of two or more members, their spread around the mean of all of them)
    dof = float(np.sum(np.maximum(counts - 1, 0)))
    if dof > 0:
        pooled_spread = float(np.sqrt(ss0.sum() / (dof * F)))
    else:
        grand = counts @ means / max(counts.sum(), 1.0)
        pooled_spread = float(np.sqrt(counts @ np.sum((means - grand) ** 2, axis=1)
                                      / (max(counts.sum() - 1, 1.0) * F)))
    components = {k: np.array([k]) for k in range(K)}  # node id -> its components
    score = {k: L[:, k] * per_frame for k in range(K)}  # node id -> (N,) per-frame log-likelihood of the group
    member = {k: labels == k for k in range(K)}
    size = {k: counts[k] for k in range(K)}
    mean = {k: means[k] for k in range(K)}
    ss = {k: ss0[k] for k in range(K)}
    fitted = {k: counts[k] >= 2 for k in range(K)}  # whether a component of the group has two or more members

    def views(a, b):
        # A component fitted to one recording explains it far better than anything else does, whatever it is, and
        # explains other recordings badly: between groups that are not both fitted to two or more recordings, the
        # dynamics are no evidence, and the movement view alone decides.
        dyn = dynamics_separation(score[a], score[b], member[a], member[b]) if fitted[a] and fitted[b] else 0.0
        if size[a] == 0 or size[b] == 0:
            return dyn / dynamics_threshold, dyn, 0.0
        if movement_scale == "pooled":
            spread = pooled_spread
        else:  # the two groups' own spread: few degrees of freedom where the groups are small
            dof_ab = size[a] + size[b] - 2
            spread = (float(np.sqrt((ss[a] + ss[b]) / (dof_ab * F))) if dof_ab > 0 and ss[a] + ss[b] > 0
                      else pooled_spread)
        # in units of the standard error of the difference of the two means: an unusual recording alone is far
        # from its movement's mean by about the spread, two movements' means by many standard errors
        se2 = 1.0 / size[a] + 1.0 / size[b]
        mov = movement_separation(mean[a], mean[b], spread * np.sqrt(se2))
        if movement_scale == "spread":  # the effect size, its sampling part removed: ~0 for two halves of one group
            mov = float(np.sqrt(max(mov ** 2 - 1.0, 0.0) * se2))
        return max(dyn / dynamics_threshold, mov / movement_threshold), dyn, mov

    pair = {(a, b): views(a, b) for a in range(K) for b in range(a + 1, K)}
    rows = np.zeros((max(K - 1, 0), 7))
    height = -np.inf
    for step in range(K - 1):
        (a, b), (sep, dyn, mov) = min(pair.items(), key=lambda item: (item[1][0], item[0]))
        node = K + step
        components[node] = np.concatenate([components.pop(a), components.pop(b)])
        score[node] = group_loglik(L, log_w, components[node]) * per_frame
        member[node] = member[a] | member[b]
        size[node] = size[a] + size[b]
        fitted[node] = fitted[a] or fitted[b]
        if size[node]:  # Ward's identity: the merged group's squared deviations from its own mean
            mean[node] = (size[a] * mean[a] + size[b] * mean[b]) / size[node]
            ss[node] = ss[a] + ss[b] + (size[a] * size[b] / size[node] * float(np.sum((mean[a] - mean[b]) ** 2))
                                        if size[a] and size[b] else 0.0)
        else:
            mean[node], ss[node] = np.zeros(F), 0.0
        for gone in (a, b):
            for table in (score, member, size, mean, ss, fitted):
                del table[gone]
        pair = {p: v for p, v in pair.items() if a not in p and b not in p}
        pair.update({(other, node): views(other, node) for other in components if other != node})
        height = max(height, sep)
        rows[step] = (a, b, height, components[node].size, sep, dyn, mov)
    return MergeTree.from_array(rows)


def movement_features(sequences, frames: int = MOVEMENT_FRAMES) -> np.ndarray:
    """(N, frames * V): each (standardised) sequence resampled linearly from its first to its last frame."""
    from balero.learn.phase import to_phase

    return np.stack([s.ravel() for s in to_phase(list(sequences), frames)])


def cut_at(tree: MergeTree, n_templates: int) -> np.ndarray:
    """(n_components,) the template of each component after the first ``n_components - n_templates`` merges.

    Templates are numbered by their smallest component, so with components sorted by decreasing weight the
    template holding the heaviest component comes first.

    Raises:
        ValueError: ``n_templates`` is not in 1..n_components.
    """
    K = tree.n_components
    if not 1 <= n_templates <= K:
        raise ValueError(f"cannot cut {K} components into {n_templates} templates: choose 1..{K}")
    parent = np.arange(2 * K - 1)
    for step in range(K - n_templates):
        a, b = tree.linkage[step, :2].astype(int)
        parent[a] = parent[b] = K + step

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i

    roots = np.array([root(k) for k in range(K)])
    _, first = np.unique(roots, return_index=True)
    order = {roots[i]: t for t, i in enumerate(sorted(first))}
    return np.array([order[r] for r in roots], dtype=np.int64)


def automatic_n_templates(tree: MergeTree, bounds=None) -> int:
    """The stopping rule: merge while the next pair's separation is below 1 (close in both views); then keep the
    number within ``bounds`` ((lo, hi) or None), which a user's range sets."""
    K = tree.n_components
    steps = 0
    while steps < K - 1 and tree.separations[steps] < 1.0:
        steps += 1
    n = K - steps
    if bounds is not None:
        lo, hi = bounds
        n = min(max(n, lo), hi, K)
    return int(n)
