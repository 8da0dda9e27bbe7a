"""An experiment: what a saved fit of the shipped demonstrations holds, component by component and template by
template (how many recordings of each style), so that a fit's errors can be told apart: components that mix styles
(which no cut of the merge tree undoes) or a cut that joins pure components.

Run: ``python benchmarks/experiments/demos_composition.py MODEL [MODEL ...]`` for models saved by
``BayesianLGSSMMixture.save`` after a fit on the shipped demonstrations (for instance by ``python
benchmarks/bench_clustering.py --datasets demos --methods balero --seeds 1 --save-models DIR``).
"""

from __future__ import annotations

import argparse

import numpy as np


def counts(styles: np.ndarray, n_styles: int) -> str:
    c = np.bincount(styles, minlength=n_styles)
    return ", ".join(f"C{s + 1} {int(n)}" for s, n in enumerate(c) if n)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("models", nargs="+")
    args = parser.parse_args(argv)
    from sklearn.metrics import adjusted_rand_score

    from balero import demos
    from balero.learn import BayesianLGSSMMixture

    data = demos.load_default()
    seqs, styles = list(data.sequences), np.asarray(data.labels)
    for path in args.models:
        model = BayesianLGSSMMixture.load(path)
        comp, templ = model.predict_components(seqs), model.predict(seqs)
        print(f"{path}: {model.n_components_} components, {model.n_templates_} templates; ARI of the templates "
              f"{adjusted_rand_score(styles, templ):.3f}, of the components {adjusted_rand_score(styles, comp):.3f}")
        for k in np.unique(comp):
            print(f"  component {k:2d} (template {model.template_of_[k]}): {counts(styles[comp == k], data.n_styles)}")
        for k in range(model.n_templates_):
            print(f"  template {k}: {counts(styles[templ == k], data.n_styles)}")


if __name__ == "__main__":
    main()
