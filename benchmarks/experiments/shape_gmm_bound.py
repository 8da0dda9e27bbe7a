"""An experiment: does a VB Gaussian mixture of time-normalised shapes put its bound's optimum at the styles?

Each shipped demonstration is resampled to ``--frames`` frames (standardised per column, flattened) and projected
on its first ``--pcs`` principal components. scikit-learn's ``BayesianGaussianMixture`` (full covariances, 20
components, Dirichlet-process weights of concentration 1/20) is then fitted twice:

- started from the styles themselves (the labels as responsibilities), and
- started from k-means with 20 clusters, followed by greedy merge moves: the 15 closest pairs of live components
  are each merged and refitted, the best merge is kept while it raises the bound.

It prints the bound, the number of templates and the ARI of each. A search that ends above the styles' bound
means the model, not the search, prefers another partition (docs/bound-analysis.md §8). Run::

    python benchmarks/experiments/shape_gmm_bound.py --frames 100 --pcs 20 40      # about 4 min per PCA size
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.cluster import KMeans
from sklearn.decomposition import PCA
from sklearn.metrics import adjusted_rand_score
from sklearn.mixture import BayesianGaussianMixture

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load, resampled  # noqa: E402

N_COMPONENTS = 20


class _StartedMixture(BayesianGaussianMixture):
    """A BayesianGaussianMixture started from given responsibilities (``start``, (N, K)) instead of k-means."""

    start = None

    def _initialize_parameters(self, X, random_state, xp=None):
        self._initialize(X, self.start)


def _fit(Z, resp):
    model = _StartedMixture(n_components=N_COMPONENTS, covariance_type="full", max_iter=300, random_state=0,
                            weight_concentration_prior=1.0 / N_COMPONENTS, reg_covar=1e-6)
    model.start = resp
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(Z)
    return model, float(np.ravel(model.lower_bound_)[-1])


def _hard(labels, n):
    resp = np.full((n, N_COMPONENTS), 1e-8)
    resp[np.arange(n), labels] = 1.0
    return resp / resp.sum(axis=1, keepdims=True)


def merge_search(Z, seed):
    """k-means with 20 clusters, then greedy merges while the bound rises. Returns (labels, bound)."""
    model, F = _fit(Z, _hard(KMeans(N_COMPONENTS, n_init=4, random_state=seed).fit_predict(Z), len(Z)))
    while True:
        R = model.predict_proba(Z)
        alive = np.flatnonzero(R.sum(axis=0) > 0.5)
        means = model.means_[alive]
        dist = ((means[:, None] - means[None]) ** 2).sum(-1)
        rows, cols = np.triu_indices(len(alive), 1)
        best = None
        for i in np.argsort(dist[rows, cols])[:15]:
            a, b = alive[rows[i]], alive[cols[i]]
            merged = R.copy()
            merged[:, a] += merged[:, b]
            merged[:, b] = 1e-8
            candidate, F_new = _fit(Z, merged / merged.sum(axis=1, keepdims=True))
            if F_new > F + 1e-6 * abs(F) and (best is None or F_new > best[1]):
                best = (candidate, F_new)
        if best is None:
            return model.predict(Z), F
        model, F = best


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--pcs", type=int, nargs="+", default=[20, 40])
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args(argv)
    seqs, labels = load("demos")
    F_all = resampled(seqs, args.frames).reshape(len(seqs), -1)
    print(f"{'PCs':>4s} {'start':24s} {'bound':>10s} {'templates':>9s} {'ARI':>6s} {'s':>6s}")
    for pcs in args.pcs:
        Z = PCA(pcs, random_state=0).fit_transform(F_all)
        model, F = _fit(Z, _hard(labels, len(Z)))
        y = model.predict(Z)
        print(f"{pcs:4d} {'styles (labels)':24s} {F:10.1f} {len(np.unique(y)):9d} "
              f"{adjusted_rand_score(labels, y):6.3f}", flush=True)
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            y, F = merge_search(Z, seed)
            print(f"{pcs:4d} {f'k-means 20 + merges, s{seed}':24s} {F:10.1f} {len(np.unique(y)):9d} "
                  f"{adjusted_rand_score(labels, y):6.3f} {time.perf_counter() - t0:6.0f}", flush=True)


if __name__ == "__main__":
    main()
