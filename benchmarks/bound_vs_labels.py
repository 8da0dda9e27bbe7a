"""Is a clustering short of the labels because of the search or because of the model? (a study side run)

Fits the study's learner (H = 35, ``mu_mode="zero"`` template selection; ``--mu-mode free`` fits the paper's own
model, with mu_t as free type-II ML estimates, instead) twice over on a labelled dataset:

- from free restarts, as ``balero run`` does (k-means and random starts, one per seed), and
- from the labels themselves (``init_params=labels``: q(z^n) starts at 0.999 on the true style).

and prints, for each fit, the bound that selects restarts (``selection_bound_``), the number of templates and the
agreement with the labels. The learner never sees the labels otherwise. It then splits each bound into its terms
(``bound_terms_``): the data fit (expected log-likelihood under q(Theta)), the parameters' KL from their priors
(summed over templates) and the assignment terms, so a partition's advantage can be read as better fit, cheaper
parameters, or both. Reading it:

- the labels' fit has the highest bound and keeps the labels: the bound prefers the true partition, and a
  shortfall of the study is a search problem (more or better restarts would close it);
- the labels' fit has the highest bound but drifts away from the labels, or a free restart beats it: the
  bound itself prefers another partition, and no search will recover the labels with this model.

Usage: python benchmarks/bound_vs_labels.py [--data FILE.npz] [--seeds 0 1 2 3] [--max-iter 150]
       [--n-components 20] [--hidden-dim 35] [--mu-mode zero|free|bayes]
"""

import argparse
import time
import warnings

import numpy as np

from balero import demos
from balero.evaluation import clustering_agreement
from balero.learn import BayesianLGSSMMixture
from balero.learn.mixture import ConvergenceWarning


def fit(sequences, labels, args, init, seed):
    model = BayesianLGSSMMixture(n_components=args.n_components, hidden_dim=args.hidden_dim, max_iter=args.max_iter,
                                 tol=1e-6, init_params=init, mu_mode=args.mu_mode, mu_refine_iter=0,
                                 random_state=seed)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(sequences)
    agreement = clustering_agreement(labels, model.responsibilities_.argmax(axis=1))
    terms = model.bound_terms_
    return dict(bound=model.selection_bound_, templates=model.n_templates_, ari=agreement.ari, nmi=agreement.nmi,
                seconds=time.perf_counter() - start, fit=terms["data_fit"], kl=sum(terms["parameter_kl"]),
                kl_per_template=sum(terms["parameter_kl"]) / model.n_templates_,
                assignments=terms["assignment_prior"] + terms["assignment_entropy"])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="a balero.demos dataset (default: the shipped demonstrations)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--max-iter", type=int, default=150, help="VB rounds per fit (the study: 150)")
    parser.add_argument("--n-components", type=int, default=20, help="K0 of every fit (the labels' fit too)")
    parser.add_argument("--hidden-dim", type=int, default=35)
    parser.add_argument("--mu-mode", choices=("zero", "free", "bayes"), default="zero",
                        help="the template-selection model (the study: zero; the paper: free)")
    args = parser.parse_args()
    data = demos.load_default() if args.data is None else demos.load(args.data)
    labels = np.asarray(data.labels)
    print(f"{len(data.sequences)} sequences, {np.unique(labels).size} labels; K0 = {args.n_components}, "
          f"H = {args.hidden_dim}, mu_mode = {args.mu_mode}, {args.max_iter} rounds per fit")
    rows = [("labels", "labels", None)] + [
        (f"seed {s} ({'kmeans' if i % 2 == 0 else 'random'})", "kmeans" if i % 2 == 0 else "random", s)
        for i, s in enumerate(args.seeds)]
    results = []
    print(f"{'start':<20} {'bound':>14} {'templates':>9} {'ARI':>6} {'NMI':>6} {'s':>6}")
    for name, init, seed in rows:
        res = fit(data.sequences, labels, args, labels if init == "labels" else init, seed)
        results.append((name, res))
        print(f"{name:<20} {res['bound']:>14.1f} {res['templates']:>9d} {res['ari']:>6.3f} {res['nmi']:>6.3f} "
              f"{res['seconds']:>6.0f}", flush=True)
    print(f"\nthe bounds' terms (mu_refine_iter = 0, so the selection bound is the final one):\n"
          f"{'start':<20} {'data fit':>12} {'param KL':>10} {'KL/template':>11} {'z terms':>8} {'fit - labels':>12} "
          f"{'KL - labels':>11}")
    for name, res in results:
        print(f"{name:<20} {res['fit']:>12.1f} {res['kl']:>10.1f} {res['kl_per_template']:>11.1f} "
              f"{res['assignments']:>8.1f} {res['fit'] - results[0][1]['fit']:>+12.1f} "
              f"{res['kl'] - results[0][1]['kl']:>+11.1f}")
    label_fit = results[0][1]
    best_name, best = max(results[1:], key=lambda x: x[1]["bound"])
    print(f"best free restart: {best_name}, bound {best['bound']:.1f}, ARI {best['ari']:.3f}; the labels' fit: bound "
          f"{label_fit['bound']:.1f} ({label_fit['bound'] - best['bound']:+.1f}), ARI {label_fit['ari']:.3f}")
    if label_fit["bound"] > best["bound"] and label_fit["ari"] >= 0.9:
        print("verdict: the bound prefers (nearly) the labels; a shortfall is a search problem")
    else:
        print("verdict: the bound prefers a partition other than the labels; more search will not recover them")


if __name__ == "__main__":
    main()
