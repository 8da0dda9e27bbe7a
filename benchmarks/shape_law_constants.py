"""The shape law's one constant, VARIANCE_KEPT, chosen by leave-one-data-set-out (docs/math.md §18.2).

The shape law (``balero.learn.shape_law``) recognises new recordings by their templates' members. What it is
judged by here is recognition itself, apart from how templates are found: on every data set, a seeded two thirds
of the recordings (the split of ``benchmarks/experiments/prefix_recognition.py``) with their true labels as the
templates; the other third is recognised, from the whole recording (its duration known) and from its first 30 %
(the duration unknown). For each candidate share of the members' spread that the factor analyser keeps, the script
prints those rates per data set; then, for every data set left out, the share of best mean score (whole + 30 %,
halved) on the others, and the share chosen on all. Also printed: the peer of docs/results.md §5 (nearest
centroid of the resampled recordings, the same split and labels). Run::

    python benchmarks/shape_law_constants.py                  # demos, BasicMotions, JapaneseVowels, GunPoint
    python benchmarks/shape_law_constants.py --datasets demos
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_clustering import load, resampled  # noqa: E402
from template_rule import two_thirds_split  # noqa: E402

SHARES = (0.8, 0.9, 0.95, 0.99)
DATASETS = ("demos", "basic_motions", "japanese_vowels", "gunpoint")


def recognition(seqs, labels, train, test, share, prefix=0.3):
    """(whole, prefix) rates of the held-out recordings named as their label."""
    from balero.learn import shape_law as sl

    classes, groups = np.unique(labels[train], return_inverse=True)
    data = sl.fit_shape_data([seqs[i] for i in train])
    law = sl.shape_law(data, groups, classes.size, random_state=0, variance_kept=share)
    whole, part = [], []
    for i in test:
        Z = (seqs[i] - law.mean) / law.scale
        whole.append(classes[np.argmax(sl.ended_loglik(law, Z) + law.log_weights)] == labels[i])
        t = max(1, int(round(prefix * len(Z))))
        ll = sl.template_loglik(law, sl.prefix_stats(law, Z[:t]))[0]
        part.append(classes[np.argmax(ll + law.log_weights)] == labels[i])
    return float(np.mean(whole)), float(np.mean(part))


def nearest_centroid(seqs, labels, train, test):
    F = resampled(seqs, 100).reshape(len(seqs), -1)
    classes = np.unique(labels[train])
    centres = np.array([F[train][labels[train] == c].mean(0) for c in classes])
    pred = classes[np.argmin(((F[test][:, None] - centres[None]) ** 2).sum(-1), axis=1)]
    return float(np.mean(pred == labels[test]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    scores = {}
    print(f"{'data set':>16s} {'share':>6s} {'whole':>6s} {'30 %':>6s} {'s':>5s}")
    for name in args.datasets:
        seqs, labels = load(name)
        labels = np.asarray(labels)
        train, test = two_thirds_split(len(seqs), args.seed)
        for share in SHARES:
            t0 = time.perf_counter()
            scores[name, share] = recognition(seqs, labels, train, test, share)
            print(f"{name:>16s} {share:6.2f} {scores[name, share][0]:6.1%} {scores[name, share][1]:6.1%} "
                  f"{time.perf_counter() - t0:5.0f}", flush=True)
        print(f"{name:>16s} peer, nearest centroid of the resampled recordings: "
              f"{nearest_centroid(seqs, labels, train, test):.1%}", flush=True)

    def best(names):
        mean = {s: np.mean([np.mean(scores[n, s]) for n in names]) for s in SHARES}
        top = max(mean.values())
        tied = [s for s in SHARES if mean[s] >= top - 1e-12]
        return tied[len(tied) // 2]  # ties towards the middle of the tied shares

    print("left out -> share chosen on the others: its whole / 30 % there")
    for name in args.datasets if len(args.datasets) > 1 else ():  # one data set leaves nothing to choose on
        share = best([n for n in args.datasets if n != name])
        print(f"{name:>16s} -> {share:.2f}: {scores[name, share][0]:.1%} / {scores[name, share][1]:.1%}")
    print(f"chosen on all: VARIANCE_KEPT = {best(args.datasets):.2f}")


if __name__ == "__main__":
    main()
