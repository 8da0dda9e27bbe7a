"""An experiment: the predicted rest faded into the template's unconditioned mean, judged as COARSENING was.

The coarsened conditional mean of the rest (``balero.learn.shape_law.predict_rest``, alpha = COARSENING) is closer
to the true rest than the template's unconditioned mean for 67-74 % of the held-out demonstrations (bar 90 %): it
is closer over the near rest nearly always and about as often as not over the far rest. A predictor that keeps the
near gain and gives up the far rest fades the prediction into the template's mean,

    rest_j = w_j * conditional_j + (1 - w_j) * mean_j,   w_j = exp(-j / (lambda t)),

j frames after the last seen, t the frames seen (so lambda is a share of the prefix, the same on every data set
whatever its frame rate). This scores it as ``benchmarks/rest_coarsening.py`` scored alpha: the five data sets with
their true labels as the templates, the seeded two-thirds split, cuts at 30, 50 and 70 %, the score of a lambda on a
data set the mean log RMS ratio to the template's mean (lower is better), and lambda chosen by
leave-one-data-set-out (``None``: no fade, balero's predictor). Prints, per data set and lambda, the share closer
than the template's mean from 50 % and the median ratio, then each set left out. docs/results.md §8 reads it. Run::

    python benchmarks/experiments/rest_fade.py          # about two minutes
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load  # noqa: E402
from rest_coarsening import CUTS, DATASETS  # noqa: E402
from template_rule import two_thirds_split  # noqa: E402

LAMBDAS = (None, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)


def ratios(name) -> np.ndarray:
    """(len(CUTS), held-out recordings, len(LAMBDAS)) RMS of the faded rest over RMS of the template's mean."""
    from balero.learn import shape_law as sl

    seqs, labels = load(name)
    labels = np.asarray(labels)
    train, test = two_thirds_split(len(seqs), 0)
    classes, groups = np.unique(labels[train], return_inverse=True)
    law = sl.shape_law(sl.fit_shape_data([seqs[i] for i in train]), groups, classes.size, random_state=0)
    out = np.full((len(CUTS), len(test), len(LAMBDAS)), np.nan)
    for j, i in enumerate(test):
        x, k = seqs[i], int(np.searchsorted(classes, labels[i]))
        T = len(x)
        mean = sl.predict_rest(law, sl.initial_stats(law), T, [k])[0]
        for c, cut in enumerate(CUTS):
            t = min(max(1, int(round(cut * T))), T - 1)
            rest = sl.predict_rest(law, sl.prefix_stats(law, (x[:t] - law.mean) / law.scale), T - t, [k])[0]
            base = np.sqrt(np.mean((mean[t:] - x[t:]) ** 2))
            steps = np.arange(1, T - t + 1)[:, None]
            for a, lam in enumerate(LAMBDAS):
                w = 1.0 if lam is None else np.exp(-steps / (lam * t))
                out[c, j, a] = np.sqrt(np.mean((w * rest + (1 - w) * mean[t:] - x[t:]) ** 2)) / base
    return out


def main():
    table = {}
    half = CUTS.index(0.5)
    for name in DATASETS:
        table[name] = r = ratios(name)
        print(f"{name}: {r.shape[1]} held-out recordings; from 50 %: closer than the template's mean / median ratio; "
              "score (30, 50, 70 %)", flush=True)
        for a, lam in enumerate(LAMBDAS):
            print(f"  lambda {str(lam):>5s}: {np.mean(r[half, :, a] < 1):5.0%} / {np.median(r[half, :, a]):.3f}; "
                  f"{np.mean(np.log(r[:, :, a])):+.4f}")
    print("left out -> lambda chosen on the others: from 50 %, closer / median ratio")
    for left, r in table.items():
        score = np.mean([np.mean(np.log(table[n]), axis=(0, 1)) for n in table if n != left], axis=0)
        a = int(np.argmin(score))
        print(f"  {left:>16s} -> {LAMBDAS[a]}: {np.mean(r[half, :, a] < 1):.0%} / {np.median(r[half, :, a]):.3f}")


if __name__ == "__main__":
    main()
