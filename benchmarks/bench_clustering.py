"""Automatic choice of templates, side by side with peers: balero without K against peers told K.

For each data set the script prints, per method, the number of clusters found against the true number, ARI, NMI
and seconds. The data sets:

- ``demos``: balero's shipped demonstrations (124 trials, 14-D, 9 presenter styles).
- ``basic_motions``: sktime's BasicMotions (80 recordings of a wrist-worn accelerometer and gyroscope, 6-D, 100
  frames, 4 activities: standing, walking, running, badminton). Real human movement recorded by others.
- ``gunpoint``: sktime's GunPoint (200 recordings of an actor's hand x-position, 1-D, 150 frames, 2 movements:
  drawing a replica gun from a holster and pointing, or pointing without it). Real human movement.
- ``watch``: seglearn's smartwatch recordings of shoulder physiotherapy (Burns et al. 2018: 140 recordings of a
  wrist-worn accelerometer and gyroscope, 6-D, 7 exercises: pendulum, abduction, forward elevation, internal and
  external rotation, trapezius extension, upright row; 10 subjects), averaged from 50 Hz to 10 Hz
  (``WATCH_DECIMATION``). Real human movement recorded by others, none of balero's constants chosen on it: a
  movement set the benchmark did not have (the file ships in the seglearn wheel, the ``bench`` extra).
- ``japanese_vowels``: sktime's JapaneseVowels (640 utterances, 12-D LPC cepstra, 7-29 frames, 9 speakers). Not a
  movement: it is here as a numerical stress test (hundreds of sequences of a few frames).

Every set ships inside a wheel (no download). ``--datasets`` defaults to the first four; ``watch`` is run by name. The peers:

- ``kmeans(K)``: k-means told the true K on each sequence resampled to 100 frames, standardised per column,
  flattened (3 seeds, the median ARI reported).
- ``dtw-kmeans(K)``: tslearn's DTW k-means told the true K (on sequences resampled to 50 frames, for speed).
- ``var1-kmeans(K)``: k-means told K on each sequence's least-squares VAR(1) coefficients (a dynamics peer).
- ``bgm``: scikit-learn's BayesianGaussianMixture on 20 PCA components of the resampled features, 30 components,
  not told K.
- ``bic-kmeans``: k-means on the same 20 PCA components with K chosen by BIC (2 to 20) under a mixture of
  isotropic Gaussians of one shared variance: the likelihood view of k-means, not told K.
- ``silhouette-kmeans``: k-means on the resampled features with K chosen by the silhouette (2 to 20): a
  geometric criterion, not told K.
- ``balero``: ``BayesianLGSSMMixture`` not told K (its automatic templates, docs/math.md §16), and ``balero(K)``:
  the same fit's merge tree cut at the true K, with the settings given on the command line (defaults: the
  estimator's own, one frozen configuration for every data set; ``--seeds`` for several fits, ``--learner`` one
  of ``balero.learn.LEARNERS``, ``--evidence-frames``, ``--likelihood-power``, ``--hidden-dim``,
  ``--components``, ``--max-iter``).

Per data set and method: K found (the median, and the range over seeds), the true K, ARI, NMI, homogeneity and
completeness (purity alone rewards splitting) of the median run, and seconds per fit.

Run (needs the ``bench`` extra: ``pip install -e ".[bench]"``)::

    python benchmarks/bench_clustering.py                       # every data set
    python benchmarks/bench_clustering.py --methods balero --seeds 0 1 2 3 4
    python benchmarks/bench_clustering.py --datasets japanese_vowels --methods balero --seeds 0 1 2 --jobs 1 \
        --save-models DIR &                      # seeds in two processes side by side, then scored together:
    python benchmarks/bench_clustering.py --datasets japanese_vowels --methods balero --seeds 3 4 --jobs 1 \
        --save-models DIR; wait
    python benchmarks/bench_clustering.py --datasets japanese_vowels --methods balero --seeds 0 1 2 3 4 \
        --from-models DIR
    python benchmarks/bench_clustering.py --datasets gunpoint basic_motions --hidden-dim 6
    python benchmarks/bench_clustering.py --datasets basic_motions --methods balero --hidden-dim 6 \
        --learner time --evidence-frames 20
"""

from __future__ import annotations

import argparse
import os
import time
import traceback

import numpy as np
from sklearn.cluster import KMeans
from sklearn.decomposition import PCA
from sklearn.metrics import (
    adjusted_rand_score,
    completeness_score,
    homogeneity_score,
    normalized_mutual_info_score,
    silhouette_score,
)
from sklearn.mixture import BayesianGaussianMixture


def _sktime(name):
    from sktime import datasets

    loader = {"basic_motions": datasets.load_basic_motions, "gunpoint": datasets.load_gunpoint,
              "japanese_vowels": datasets.load_japanese_vowels}[name]
    X, y = loader(return_type="nested_univ")
    seqs = [np.stack([np.asarray(X.iloc[i, j], dtype=float) for j in range(X.shape[1])], axis=1)
            for i in range(len(X))]
    _, labels = np.unique(np.asarray(y), return_inverse=True)
    return seqs, labels


WATCH_DECIMATION = 5
"""The smartwatch recordings' 50 Hz averaged over blocks of 5 frames (10 Hz, 189-523 frames): the same input for
every method, within the 10-500 frames balero's defaults are for."""


def _watch():
    """seglearn's smartwatch physiotherapy recordings: 140, 6-D, 7 exercises (the file ships in the seglearn wheel,
    which is not imported: its loader is this file's ``np.load``)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("seglearn")
    if spec is None:
        raise ModuleNotFoundError("the watch data set ships in seglearn: pip install -e '.[bench]'")
    data = np.load(Path(spec.submodule_search_locations[0]) / "data" / "watch_dataset.npy", allow_pickle=True).item()
    n = WATCH_DECIMATION
    seqs = [np.asarray(x, dtype=float)[: len(x) // n * n].reshape(len(x) // n, n, -1).mean(axis=1) for x in data["X"]]
    return seqs, np.asarray(data["y"], dtype=np.int64)


def load(name):
    """(list of (T_i, D) arrays, (N,) integer labels) of a data set."""
    if name == "demos":
        from balero import demos

        data = demos.load_default()
        return list(data.sequences), np.asarray(data.labels)
    if name == "watch":
        return _watch()
    return _sktime(name)


def standardised(seqs):
    """The sequences standardised per column over all their frames (a constant column is only centred)."""
    stacked = np.concatenate(seqs)
    mean, scale = stacked.mean(0), np.where(stacked.std(0) > 0, stacked.std(0), 1.0)
    return [(s - mean) / scale for s in seqs]


def resampled(seqs, n_frames):
    """(N, n_frames, D) features: each sequence standardised per column, then resampled to ``n_frames``."""
    out = []
    for s in standardised(seqs):
        u = np.linspace(0, len(s) - 1, n_frames)
        out.append(np.stack([np.interp(u, np.arange(len(s)), s[:, j]) for j in range(s.shape[1])], 1))
    return np.stack(out)


def score(labels, pred):
    return len(np.unique(pred)), adjusted_rand_score(labels, pred), normalized_mutual_info_score(labels, pred)


def peer_kmeans(seqs, K):
    F = resampled(seqs, 100).reshape(len(seqs), -1)
    return [KMeans(K, n_init=10, random_state=s).fit_predict(F) for s in range(3)]


def peer_dtw(seqs, K):
    from tslearn.clustering import TimeSeriesKMeans

    F = resampled(seqs, 50)
    return [TimeSeriesKMeans(K, metric="dtw", n_init=2, max_iter=20, random_state=0).fit_predict(F)]


def peer_bgm(seqs, K):
    F = resampled(seqs, 100).reshape(len(seqs), -1)
    Z = PCA(min(20, len(seqs) - 1, F.shape[1]), random_state=0).fit_transform(F)
    return [BayesianGaussianMixture(n_components=30, max_iter=1000, random_state=s).fit_predict(Z) for s in range(3)]


K_RANGE = range(2, 21)


def _shape_pcs(seqs):
    F = resampled(seqs, 100).reshape(len(seqs), -1)
    return PCA(min(20, len(seqs) - 1, F.shape[1]), random_state=0).fit_transform(F)


def peer_bic_kmeans(seqs, K):
    """K by BIC: -2 log-likelihood of the hard k-means partition under isotropic Gaussians with one shared variance
    (and the partition's mixing weights) + (K d + K) log N, the K d means, the K - 1 weights and the variance."""
    Z = _shape_pcs(seqs)
    N, d = Z.shape
    best = None
    for k in (k for k in K_RANGE if k < N):
        km = KMeans(k, n_init=10, random_state=0).fit(Z)
        var = km.inertia_ / (N * d)
        counts = np.bincount(km.labels_, minlength=k)
        loglik = -0.5 * N * d * (np.log(2 * np.pi * var) + 1) + np.sum(counts * np.log(np.maximum(counts, 1) / N))
        bic = -2 * loglik + (k * d + k) * np.log(N)
        if best is None or bic < best[0]:
            best = (bic, km.labels_)
    return [best[1]]


def peer_silhouette_kmeans(seqs, K):
    F = resampled(seqs, 100).reshape(len(seqs), -1)
    best = None
    for k in (k for k in K_RANGE if k < len(seqs)):
        labels = KMeans(k, n_init=10, random_state=0).fit_predict(F)
        s = silhouette_score(F, labels)
        if best is None or s > best[0]:
            best = (s, labels)
    return [best[1]]


def balero_fits(seqs, K, args, dataset="data"):
    """One fit per seed with one frozen configuration (the estimator's defaults unless the command line says
    otherwise): the automatic templates, and the same fit's merge tree cut at the true K (balero told K; None
    where the bound kept fewer than K components)."""
    import copy

    from balero.learn import LEARNERS, BayesianLGSSMMixture

    kw = {"n_jobs": args.jobs, **LEARNERS[args.learner]}
    for name, value in (("evidence_frames", args.evidence_frames), ("likelihood_power", args.likelihood_power),
                        ("hidden_dim", args.hidden_dim), ("max_iter", args.max_iter), ("n_init", args.n_init),
                        ("init_params", args.init_params)):
        if value:
            kw[name] = value
    if args.components:
        kw["n_components"] = args.components if len(args.components) > 1 else args.components[0]
    auto, told = [], []
    for seed in args.seeds:
        if args.from_models:  # fits saved by --save-models, e.g. seeds run as separate processes side by side
            model = BayesianLGSSMMixture.load(model_path(args.from_models, dataset, seed))
        else:
            model = BayesianLGSSMMixture(random_state=seed, **kw).fit(seqs)
        if args.save_models:
            model.save(model_path(args.save_models, dataset, seed))
        auto.append(model.predict(seqs))
        told.append(copy.deepcopy(model).recut(K).predict(seqs)
                    if K <= model.n_components_ and model.template_rule == "tree" else None)
    return auto, told


def model_path(folder: str, dataset: str, seed: int) -> str:
    return os.path.join(folder, f"{dataset}-seed{seed}.npz")


def peer_var1(seqs, K):
    """k-means told K on each sequence's VAR(1) fit (v_t = A v_{t-1} + c, least squares), standardised."""
    feats = []
    for s in standardised(seqs):
        X = np.hstack([s[:-1], np.ones((len(s) - 1, 1))])
        coef, *_ = np.linalg.lstsq(X, s[1:], rcond=None)
        feats.append(coef.ravel())
    F = np.array(feats)
    F = (F - F.mean(0)) / np.where(F.std(0) > 0, F.std(0), 1.0)
    return [KMeans(K, n_init=10, random_state=s).fit_predict(F) for s in range(3)]


METHODS = {"kmeans(K)": peer_kmeans, "dtw-kmeans(K)": peer_dtw, "var1-kmeans(K)": peer_var1, "bgm": peer_bgm,
           "bic-kmeans": peer_bic_kmeans, "silhouette-kmeans": peer_silhouette_kmeans}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--datasets", nargs="+", default=["demos", "basic_motions", "gunpoint", "japanese_vowels"])
    parser.add_argument("--methods", nargs="+", default=list(METHODS) + ["balero"])
    parser.add_argument("--hidden-dim", type=int, default=None)
    parser.add_argument("--components", type=int, nargs="+", default=None)
    parser.add_argument("--max-iter", type=int, default=None)
    parser.add_argument("--n-init", type=int, default=None)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--learner", default="time", help="one of balero.learn.LEARNERS (default: %(default)s)")
    parser.add_argument("--evidence-frames", type=float, default=None, help="coarsening (docs/math.md §15.3)")
    parser.add_argument("--likelihood-power", type=float, default=None, help="tempering (docs/math.md §15.3)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="balero's seeds (K found: median, range)")
    parser.add_argument("--init-params", default=None, help="balero's start (BayesianLGSSMMixture's init_params; "
                        "default: the estimator's)")
    parser.add_argument("--save-models", metavar="DIR", default=None,
                        help="save each balero fit as DIR/<data set>-seed<seed>.npz (BayesianLGSSMMixture.load)")
    parser.add_argument("--from-models", metavar="DIR", default=None,
                        help="score the fits saved in DIR by --save-models instead of fitting (the same --seeds)")
    args = parser.parse_args(argv)
    if args.from_models:
        missing = [p for name in args.datasets for seed in args.seeds
                   if not os.path.exists(p := model_path(args.from_models, name, seed))]
        if missing:
            parser.error(f"--from-models: no saved fit {missing[0]}")
        if args.save_models:
            parser.error("--from-models and --save-models together would only copy the fits")
    if args.save_models:  # refused before any fit, not after an hour of them
        os.makedirs(args.save_models, exist_ok=True)
        taken = [p for name in args.datasets for seed in args.seeds
                 if os.path.exists(p := model_path(args.save_models, name, seed))]
        if taken:
            parser.error(f"--save-models would write over {taken[0]} (choose another folder)")
    print(f"{'data set':16s} {'method':19s} {'K found':>9s} {'K true':>6s} {'ARI':>6s} {'NMI':>6s} {'hom':>6s} "
          f"{'compl':>6s} {'s':>7s}")
    for name in args.datasets:
        seqs, labels = load(name)
        K = int(labels.max()) + 1
        for method in args.methods:
            t0 = time.perf_counter()
            try:
                if method == "balero":
                    auto, told = balero_fits(seqs, K, args, name)
                    tag = (f"balero:{args.learner}" + (f",c={args.evidence_frames:g}" if args.evidence_frames else "")
                           + (f",b={args.likelihood_power:g}" if args.likelihood_power else ""))
                    runs = [(tag, auto), (tag + "(K)", [p for p in told if p is not None] or None)]
                else:
                    runs = [(method, METHODS[method](seqs, K))]
            except Exception as err:  # a crash is a result here: print it and go on
                print(f"{name:16s} {method:19s} CRASHED: {type(err).__name__}: {err}")
                traceback.print_exc(limit=3)
                continue
            seconds = (time.perf_counter() - t0) / max(len(runs[0][1]), 1)
            if method == "balero" and args.from_models:
                seconds = float("nan")  # loaded, not fitted: the fits' own runs printed their seconds
            for label, preds in runs:
                if not preds:
                    print(f"{name:16s} {label:19s} {'n/a: fewer components than K':>30s}")
                    continue
                print(row(name, label, labels, preds, K, seconds), flush=True)


def row(name, label, labels, preds, K, seconds):
    """One line: K found (median, and the range over the runs), then the median run's scores."""
    scores = sorted((score(labels, p) for p in preds), key=lambda s: s[1])
    k_found, ari, nmi = scores[len(scores) // 2]
    ks = [s[0] for s in scores]
    pred = next(p for p in preds if score(labels, p)[1] == ari)
    hom, comp = homogeneity_score(labels, pred), completeness_score(labels, pred)
    found = f"{int(np.median(ks))}" + (f" {min(ks)}-{max(ks)}" if min(ks) != max(ks) else "")
    return (f"{name:16s} {label:19s} {found:>9s} {K:6d} {ari:6.3f} {nmi:6.3f} {hom:6.3f} {comp:6.3f} "
            f"{seconds:7.1f}")


if __name__ == "__main__":
    main()
