"""An experiment: where does the bound of the phase-indexed learner put the shipped demonstrations' styles?

For each ``--evidence-frames`` value (``none`` is the full likelihood) and ``--hidden-dim``, the phase-indexed
learner (``balero.learn.LEARNERS["phase"]``: 100 phase frames, free mu_t) is fitted to the shipped demonstrations
from five starts, one restart each (seed 0, 150 rounds): the styles themselves (``init_params`` = the labels),
k-means with 20 and with 40 components, random responsibilities over 30, and k-means with 20 followed by merge
moves (4 candidates a round). It prints each fit's bound, templates and ARI. A start that ends above the styles'
bound means the model prefers another partition (docs/bound-analysis.md §10).

``--synthetic`` instead fits every learner of ``LEARNERS`` to the two synthetic sets of tests/learn/test_phase.py
(two shapes of one linear dynamics; one shape with onset and tempo variation) and prints the templates found.

Run::

    python benchmarks/experiments/phase_bound.py --evidence-frames 20 40 60 none     # 5-25 min per value
    python benchmarks/experiments/phase_bound.py --hidden-dim 10 --evidence-frames none 40
    python benchmarks/experiments/phase_bound.py --synthetic                          # about 1 min
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from sklearn.metrics import adjusted_rand_score

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load  # noqa: E402

STARTS = {
    "the styles (labels)": lambda y: dict(init_params=y, n_components=20),
    "k-means 20": lambda y: dict(init_params="kmeans", n_components=20),
    "k-means 40": lambda y: dict(init_params="kmeans", n_components=40),
    "random 30": lambda y: dict(init_params="random", n_components=30),
    "k-means 20 + merges": lambda y: dict(init_params="kmeans", n_components=20, merge_moves=4),
}


def demos(args):
    from balero.learn import LEARNERS, BayesianLGSSMMixture

    seqs, y = load("demos")
    print(f"{'c':>5s} {'H':>3s} {'start':22s} {'bound':>10s} {'templates':>9s} {'ARI':>6s} {'s':>5s}")
    for c in args.evidence_frames:
        for name, start in STARTS.items():
            t0 = time.perf_counter()
            kw = {**LEARNERS["phase"], "evidence_frames": None if c == "none" else float(c), **start(y)}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = BayesianLGSSMMixture(hidden_dim=args.hidden_dim, max_iter=150, random_state=0, **kw).fit(seqs)
            ari = adjusted_rand_score(y, model.predict(seqs))
            print(f"{c:>5s} {args.hidden_dim:3d} {name:22s} {model.lower_bound_:10.1f} {model.n_templates_:9d} "
                  f"{ari:6.3f} {time.perf_counter() - t0:5.0f}", flush=True)


def synthetic():
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests" / "learn"))
    from test_phase import _two_shapes

    from balero.learn import LEARNERS, BayesianLGSSMMixture

    print(f"{'learner':8s} {'two shapes: templates, ARI':28s} {'one shape: templates':20s}")
    for name, kw in LEARNERS.items():
        found = []
        for same, seed in [(False, 3), (True, 4)]:
            seqs, labels = _two_shapes(np.random.default_rng(seed), same_shape=same)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = BayesianLGSSMMixture(n_components=6, hidden_dim=4, max_iter=80, n_init=2, random_state=0,
                                             **kw).fit(seqs)
            found.append((model.n_templates_, adjusted_rand_score(labels, model.predict(seqs))))
        print(f"{name:8s} {found[0][0]:d}, {found[0][1]:.2f}{'':21s} {found[1][0]:d}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--evidence-frames", nargs="+", default=["20", "40", "60", "none"])
    parser.add_argument("--hidden-dim", type=int, default=35)
    parser.add_argument("--synthetic", action="store_true")
    args = parser.parse_args(argv)
    synthetic() if args.synthetic else demos(args)


if __name__ == "__main__":
    main()
