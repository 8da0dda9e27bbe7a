"""An experiment: what a saved fit of the shipped demonstrations holds, component by component and template by
template (how many recordings of each style), so that a fit's errors can be told apart: components that mix styles
(which no cut of the merge tree undoes) or a cut that joins pure components.

Run: ``python benchmarks/experiments/demos_composition.py MODEL [MODEL ...]`` for models saved by
``BayesianLGSSMMixture.save`` after a fit on the shipped demonstrations (for instance by ``python
benchmarks/bench_clustering.py --datasets demos --methods balero --seeds 1 --save-models DIR``), and
``--starts SEED [SEED ...]`` for the k-means start of the estimator's defaults with those ``random_state`` (one
restart of 20 components, its generator spawned as ``fit`` spawns it; ``--init kmeans10`` for that start instead):
the start's clusters that mix styles.
"""

from __future__ import annotations

import argparse

import numpy as np


def counts(styles: np.ndarray, n_styles: int) -> str:
    c = np.bincount(styles, minlength=n_styles)
    return ", ".join(f"C{s + 1} {int(n)}" for s, n in enumerate(c) if n)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("models", nargs="*")
    parser.add_argument("--starts", type=int, nargs="*", default=[], metavar="SEED")
    parser.add_argument("--init", default="kmeans", help="the start --starts reproduces: 'kmeans' (the defaults') or "
                        "'kmeans10'")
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
    for seed in args.starts:
        print_start(seqs, styles, seed, data.n_styles, args.init)


def print_start(seqs, styles, seed: int, n_styles: int, init: str = "kmeans") -> None:
    """The k-means start of ``BayesianLGSSMMixture(random_state=seed)`` (the defaults: one restart of 20
    components), reproduced as ``fit`` makes it, and its clusters that hold more than one style."""
    from sklearn.metrics import homogeneity_score

    from balero.learn import BayesianLGSSMMixture
    from balero.learn.data import fit_standardisation, pack_sequences
    from balero.learn.initialization import initial_responsibilities
    from balero.learn.settings import restart_seeds

    defaults = BayesianLGSSMMixture()
    assert defaults.n_init == 1 and defaults.n_components == 20, "the reproduction assumes one restart of 20"
    data, order = pack_sequences(seqs, fit_standardisation(seqs))  # as fit packs them
    truth = styles[order]
    rng = np.random.default_rng(restart_seeds(seed, 1)[0])
    labels = initial_responsibilities(data, 20, init, rng).argmax(axis=1)
    mixed = [counts(truth[labels == k], n_styles) for k in np.unique(labels) if np.unique(truth[labels == k]).size > 1]
    print(f"{init} start of random_state={seed}: homogeneity {homogeneity_score(truth, labels):.3f}; clusters of "
          f"several styles: {'; '.join(mixed) or 'none'}")


if __name__ == "__main__":
    main()
