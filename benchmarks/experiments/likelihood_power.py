"""An experiment: how the number of templates and their agreement with the labels move with the tempering power.

Fits ``BayesianLGSSMMixture(likelihood_power=b)`` (docs/math.md §15.3: every sequence's likelihood raised to the
power b) for each ``--powers`` value on each ``--datasets`` set of ``benchmarks/bench_clustering.py``, one
k-means-started restart from ``--components`` components, and prints the templates found, ARI, NMI, the bound
and the seconds. Run::

    python benchmarks/experiments/likelihood_power.py --datasets demos --hidden-dim 35 --powers 1 0.5 0.3 0.2 0.15 0.1
    python benchmarks/experiments/likelihood_power.py --datasets basic_motions --hidden-dim 6 --powers 1 0.3 0.2 0.1

(demos: about 4-12 minutes per power on 2 cores; basic_motions: under a minute.)
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load, score  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--datasets", nargs="+", default=["demos"])
    parser.add_argument("--powers", type=float, nargs="+", default=[1.0, 0.5, 0.3, 0.2, 0.15, 0.1])
    parser.add_argument("--hidden-dim", type=int, default=35)
    parser.add_argument("--components", type=int, default=20)
    parser.add_argument("--learner", default="time", help="one of balero.learn.LEARNERS (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    from balero.learn import LEARNERS, BayesianLGSSMMixture

    print(f"{'data set':16s} {'learner':8s} {'power':>6s} {'K found':>8s} {'K true':>6s} {'ARI':>6s} {'NMI':>6s} "
          f"{'bound':>12s} {'s':>6s}")
    for name in args.datasets:
        seqs, labels = load(name)
        for power in args.powers:
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = BayesianLGSSMMixture(n_components=args.components, hidden_dim=args.hidden_dim, n_init=1,
                                             random_state=args.seed, likelihood_power=power,
                                             **LEARNERS[args.learner]).fit(seqs)
            k, ari, nmi = score(labels, model.predict(seqs))
            print(f"{name:16s} {args.learner:8s} {power:6.3g} {k:8d} {int(labels.max()) + 1:6d} {ari:6.3f} {nmi:6.3f} "
                  f"{model.lower_bound_:12.1f} {time.perf_counter() - t0:6.0f}", flush=True)


if __name__ == "__main__":
    main()
