"""An experiment: does the largest number of components considered change the templates? (docs/bound-analysis.md §12)

Fits the estimator's defaults, ``random_state=0``, on subsets of the shipped demonstrations (one style alone; three
styles) from several ``n_components`` and prints the components the bound kept, the templates of the automatic
cut and their ARI against the styles. Run::

    python benchmarks/experiments/template_stress.py                          # about 30 min on 2 cores
    python benchmarks/experiments/template_stress.py --styles 0 --components 5
    balero demos --n 124 --seed 5 --jobs 2 --max-attempts 40 --out second.npz      # a second presenter's run
    python benchmarks/experiments/template_stress.py --doubled second.npz --components 20

``--doubled FILE`` fits the shipped demonstrations together with FILE's (the presenter's recordings doubled: the
issue's bar is 9 +- 1 templates) instead of the subsets.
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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--styles", type=int, nargs="+", action="append",
                        help="one subset of styles per use (default: 0, then 0 3 6)")
    parser.add_argument("--components", type=int, nargs="+", default=[5, 20, 50])
    parser.add_argument("--doubled", metavar="FILE", help="a second presenter's demonstrations (.npz) to fit together "
                        "with the shipped ones, instead of the subsets")
    args = parser.parse_args(argv)
    from balero.learn import BayesianLGSSMMixture

    seqs, labels = load("demos")
    subsets = [np.isin(labels, styles) for styles in args.styles or [[0], [0, 3, 6]]]
    names = [" ".join(map(str, styles)) for styles in args.styles or [[0], [0, 3, 6]]]
    if args.doubled:
        from balero import demos

        second = demos.dataset.load(args.doubled)
        if second.style_names != demos.load_default().style_names:
            raise SystemExit(f"{args.doubled}: its styles {second.style_names} are not the shipped ones")
        seqs, labels = seqs + list(second.sequences), np.concatenate([labels, np.asarray(second.labels)])
        subsets, names = [np.ones(len(seqs), bool)], [f"all x2 ({len(seqs)})"]
    print(f"{'styles':>10s} {'n_components':>12s} {'components':>10s} {'templates':>9s} {'ARI':>6s} {'s':>6s}")
    for name, mask in zip(names, subsets):
        keep = np.flatnonzero(mask)
        subset = [seqs[i] for i in keep]
        for K0 in args.components:
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                model = BayesianLGSSMMixture(n_components=K0, random_state=0).fit(subset)
            ari = adjusted_rand_score(labels[keep], model.predict(subset))
            print(f"{name:>10s} {K0:12d} {model.n_components_:10d} {model.n_templates_:9d} "
                  f"{ari:6.3f} {time.perf_counter() - t0:6.0f}", flush=True)


if __name__ == "__main__":
    main()
