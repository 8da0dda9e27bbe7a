"""The predicted rest's one constant, COARSENING, chosen by leave-one-data-set-out (docs/math.md §18.4).

The shape law's exact conditional mean of the rest of a movement is worse than the template's unconditioned mean
on the shipped demonstrations: the AR(1) residual counts a prefix of t frames as far more evidence about the
weights and the duration than it holds, so the posterior follows the prefix's last frames into the rest. balero
predicts the rest under the coarsened posterior instead, the prefix's likelihood raised to
beta_t = alpha / (alpha + t) (``balero.learn.shape_law.COARSENING`` is alpha: the prefix counts as about alpha
independent frames, however long it is).

What it is judged by: on every data set (the demonstrations, BasicMotions, JapaneseVowels, GunPoint and the
smartwatch exercises of ``bench_clustering.py``), a seeded two thirds of the recordings (the split of
``benchmarks/experiments/prefix_recognition.py``) with their true labels as the templates; each recording of the
other third is cut at 30 %, 50 % and 70 % of its frames, and the rest predicted under its own label's law is
compared with the truth by RMS (recorded units), as a ratio to the RMS of the template's unconditioned mean. The
score of an alpha on a data set is the mean log ratio over its recordings and the three cuts (the geometric mean
of the ratio: scale-free, so that every data set weighs alike); alpha is the grid point of the lowest mean score
over the data sets, and leave-one-data-set-out reports each set's figures under the alpha chosen on the others.
``--measure`` stores the ratios in ``rest_coarsening_measurements.npz`` beside this script; without it the
choice is recomputed from that file, as ``tests/learn/test_shape_law.py`` does. Run::

    python benchmarks/rest_coarsening.py --measure     # about a minute on 2 cores
    python benchmarks/rest_coarsening.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

MEASUREMENTS = Path(__file__).with_name("rest_coarsening_measurements.npz")
ALPHAS = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0, np.inf)
"""Candidate alphas; inf is the exact conditional mean (no coarsening)."""
CUTS = (0.3, 0.5, 0.7)
DATASETS = ("demos", "basic_motions", "japanese_vowels", "gunpoint", "watch")


def ratios(seqs, labels, train, test) -> np.ndarray:
    """(len(CUTS), len(test), len(ALPHAS)) RMS of the predicted rest over RMS of the template's mean."""
    from balero.learn import shape_law as sl

    classes, groups = np.unique(labels[train], return_inverse=True)
    law = sl.shape_law(sl.fit_shape_data([seqs[i] for i in train]), groups, classes.size, random_state=0)
    out = np.full((len(CUTS), len(test), len(ALPHAS)), np.nan)
    for j, i in enumerate(test):
        x, k = seqs[i], int(np.searchsorted(classes, labels[i]))
        T = len(x)
        mean = sl.predict_rest(law, sl.initial_stats(law), T, [k])[0]
        for c, cut in enumerate(CUTS):
            t = min(max(1, int(round(cut * T))), T - 1)
            stats = sl.prefix_stats(law, (x[:t] - law.mean) / law.scale)
            base = np.sqrt(np.mean((mean[t:] - x[t:]) ** 2))
            for a, alpha in enumerate(ALPHAS):
                rest = sl.predict_rest(law, stats, T - t, [k], coarsening=None if np.isinf(alpha) else alpha)[0]
                out[c, j, a] = np.sqrt(np.mean((rest - x[t:]) ** 2)) / base
    return out


def measure(names, path=MEASUREMENTS, seed=0):
    from bench_clustering import load
    from template_rule import two_thirds_split

    stored = {"alphas": np.array(ALPHAS), "cuts": np.array(CUTS)}
    for name in names:
        seqs, labels = load(name)
        train, test = two_thirds_split(len(seqs), seed)
        stored[name] = ratios(seqs, np.asarray(labels), train, test)
        print(f"measured {name}: {len(test)} held-out recordings", flush=True)
    np.savez_compressed(path, **stored)


def load_measurements(path=MEASUREMENTS) -> tuple[np.ndarray, dict]:
    """(alphas, {data set: (cuts, recordings, alphas) ratios})."""
    with np.load(path, allow_pickle=False) as npz:
        return npz["alphas"], {k: npz[k] for k in npz.files if k not in ("alphas", "cuts")}


def scores(table: dict) -> dict:
    """{data set: (alphas,) mean log ratio over its recordings and cuts}."""
    return {name: np.mean(np.log(r), axis=(0, 1)) for name, r in table.items()}


def choose(alphas, table: dict, names) -> float:
    """The alpha of the lowest mean score over ``names`` (ties: the larger alpha, the smaller departure)."""
    mean = np.mean([scores(table)[n] for n in names], axis=0)
    best = np.flatnonzero(mean <= mean.min() + 1e-12)
    return float(alphas[best[-1]])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--measure", action="store_true", help="predict the rests and store the ratios")
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--measurements", type=Path, default=MEASUREMENTS)
    args = parser.parse_args(argv)
    if args.measure:
        measure(args.datasets, args.measurements)
    alphas, table = load_measurements(args.measurements)
    half = CUTS.index(0.5)
    print("per data set and alpha, from 50 % of each held-out recording: the share of recordings whose predicted rest "
          "is closer than the template's mean, and the median RMS ratio")
    print(f"{'alpha':>8s} " + " ".join(f"{n:>22s}" for n in table))
    for a, alpha in enumerate(alphas):
        cells = [f"{np.mean(r[half, :, a] < 1):6.0%} {np.median(r[half, :, a]):6.3f}" for r in table.values()]
        print(f"{alpha:8g} " + " ".join(f"{c:>22s}" for c in cells))
    print("left out -> alpha chosen on the others: its share closer / median ratio from 30, 50, 70 %")
    for name, r in table.items() if len(table) > 1 else ():  # one data set leaves nothing to choose on
        alpha = choose(alphas, table, [n for n in table if n != name])
        a = int(np.flatnonzero(alphas == alpha)[0])
        figures = ", ".join(f"{np.mean(r[c, :, a] < 1):.0%} / {np.median(r[c, :, a]):.3f}" for c in range(len(CUTS)))
        print(f"{name:>16s} -> {alpha:g}: {figures}")
    print(f"chosen on all: COARSENING = {choose(alphas, table, list(table)):g}")


if __name__ == "__main__":
    main()
