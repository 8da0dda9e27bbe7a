"""An experiment: how pure the k-means start of a fit is, per data set, under four weightings of its features.

Held assignments (docs/math.md §9.5) keep the k-means start's clusters for 30 rounds, so a fit is only as pure as
its start. The start clusters ``balero.learn.initialization.sequence_features``: each recording resampled at 32
points (the movement's shape) and its lag-0 and lag-1 covariances (its dynamics), each block scaled to unit mean
variance per feature. This prints, per data set of ``benchmarks/template_rule.py``, the mean homogeneity (over
five seeds) of k-means with min(20, N) clusters, the estimator's default start, under:

- ``per-feature``: the shipped scaling (the shape block, with more features, weighs more);
- ``per-block``: each block scaled to the same total variance;
- ``dynamics``: the two covariance blocks alone;
- ``shape``: the resampled recording alone.

Run: ``python benchmarks/experiments/kmeans_start.py [--datasets demos basic_motions ...]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from template_rule import DATASETS, load  # noqa: E402

WEIGHTINGS = ("per-feature", "per-block", "dynamics", "shape")


def features(data, weighting: str) -> np.ndarray:
    """The start's features (N, F) under one weighting."""
    from balero.learn.initialization import sequence_features

    X = sequence_features(data)
    if weighting == "per-feature":
        return X
    V = data.v.shape[2]
    sizes = np.cumsum([0, X.shape[1] - 2 * V * V, V * V, V * V])
    blocks = [X[:, a:b] / np.sqrt(b - a) for a, b in zip(sizes[:-1], sizes[1:])]  # equal total variance
    return {"per-block": np.hstack(blocks), "dynamics": np.hstack(blocks[1:]), "shape": blocks[0]}[weighting]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args(argv)
    from sklearn.metrics import homogeneity_score

    from balero.learn.data import fit_standardisation, pack_sequences
    from balero.learn.initialization import kmeans_labels

    print(f"{'data set':22s} {'N':>4s} " + " ".join(f"{w:>11s}" for w in WEIGHTINGS))
    for name in args.datasets:
        seqs, labels = load(name)
        data, order = pack_sequences(seqs, fit_standardisation(seqs))  # as the estimator packs them
        truth = np.asarray(labels)[order]
        row = []
        for weighting in WEIGHTINGS:
            X = features(data, weighting)
            row.append(np.mean([homogeneity_score(truth, kmeans_labels(X, min(20, len(seqs)),
                                                                       np.random.default_rng(seed)))
                                for seed in range(args.seeds)]))
        print(f"{name:22s} {len(seqs):4d} " + " ".join(f"{h:11.3f}" for h in row), flush=True)


if __name__ == "__main__":
    main()
