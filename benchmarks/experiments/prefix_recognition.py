"""An experiment: recognising a movement while it unfolds, from the first part of its recording.

A time-indexed template's evidence for a prefix of t frames is the filter's over those t steps (docs/math.md §4:
the bound L_nk needs no future frames), so ``predict_proba`` on a prefix is already the posterior over templates
given what has been seen. This fits the default learner (``LEARNERS["time"]``) on two thirds of the shipped
demonstrations (a seeded split), then, for every held-out recording and each prefix fraction, prints how often
the template chosen from the prefix is the one chosen from the whole recording, and how often its members'
majority style is the recording's style ("style"); under the shape laws also how often it is the recording's style's
template, the one holding most of that style's training recordings ("its template": a template that joins two
styles is then right for both, and the join is left to ARI to count; ``template_rule.style_templates``). Run::

    python benchmarks/experiments/prefix_recognition.py                    # the estimator's defaults
    python benchmarks/experiments/prefix_recognition.py --max-iter 40 --mu-refine-iter 20   # the quick study's
    python benchmarks/experiments/prefix_recognition.py --hidden-dim 8                      # a smaller H
    python benchmarks/experiments/prefix_recognition.py --from-labels                       # one LGSSM per style
    python benchmarks/experiments/prefix_recognition.py --save MODEL         # the defaults' fit, saved
    python benchmarks/experiments/prefix_recognition.py --model MODEL        # a model fitted on the split's two thirds
    python benchmarks/experiments/prefix_recognition.py --init-params kmeans10 --save MODEL   # the k-means start

Besides the LGSSMs' ``predict``, it prints recognition under the templates' shape laws (``recognize_proba``,
docs/math.md §18), from the whole recording and, the duration unknown, from each prefix.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load  # noqa: E402
from template_rule import style_templates, template_styles, two_thirds_split  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0])
    parser.add_argument("--max-iter", type=int, default=None, help="default: the estimator's")
    parser.add_argument("--mu-refine-iter", type=int, default=None, help="default: the estimator's")
    parser.add_argument("--hold-assignments", type=int, default=None, help="default: the estimator's")
    parser.add_argument("--hidden-dim", type=int, default=None, help="default: the estimator's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--init-params", default=None, help="the estimator's start (init_params; default: the "
                        "estimator's), e.g. kmeans10")
    parser.add_argument("--from-labels", action="store_true",
                        help="the ceiling of one LGSSM per style: one component per style, started from the training "
                        "recordings' labels and held there throughout (templates = components)")
    parser.add_argument("--model", help="a model saved by BayesianLGSSMMixture.save, fitted on this split's training "
                        "part (skips the fit)")
    parser.add_argument("--save", help="save the fitted model here (BayesianLGSSMMixture.save), for --model and "
                        "streaming_recognition.py --model")
    parser.add_argument("--templates", type=int, default=None,
                        help="re-cut the model's merge tree into this many templates before scoring (default: its cut)")
    parser.add_argument("--learner", default="time", help="one of balero.learn.LEARNERS; a phase-indexed one scores "
                        "whole movements only (docs/math.md §15.2), so it prints the whole recording's row")
    args = parser.parse_args(argv)
    if args.init_params is not None and (args.from_labels or args.model):
        parser.error("--init-params is a fit's start: it does not go with --from-labels or --model")
    from sklearn.metrics import homogeneity_score

    from balero.learn import LEARNERS, BayesianLGSSMMixture

    seqs, labels = load("demos")
    train, test = two_thirds_split(len(seqs), args.seed)  # the split template_rule.py measures as demos-two-thirds
    rounds = {name: value for name, value in (("max_iter", args.max_iter), ("mu_refine_iter", args.mu_refine_iter),
                                              ("hold_assignments", args.hold_assignments),
                                              ("hidden_dim", args.hidden_dim)) if value is not None}
    start = dict(n_components=20)
    if args.init_params is not None:
        start["init_params"] = args.init_params
    if args.from_labels:  # held for every round (the refinement's too), each style's own LGSSM
        start = dict(n_components=int(labels.max()) + 1, init_params=labels[train], template_rule="components",
                     hold_assignments=10**9)
        rounds.setdefault("max_iter", 80)  # a held fit cannot stop on tol
    if args.model:
        model = BayesianLGSSMMixture.load(args.model)
        if getattr(model, "shape_data_", None) is None:  # saved before balero kept it: from the same recordings
            from balero.learn.shape_law import fit_shape_data

            model.shape_data_ = fit_shape_data([seqs[i] for i in train])
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = BayesianLGSSMMixture(random_state=args.seed, **{**LEARNERS[args.learner], **start, **rounds}).fit(
                [seqs[i] for i in train])
        if args.save:
            model.save(args.save)
    if args.templates is not None:
        model.recut(args.templates)

    def majority_style(assigned, n_groups):
        """Each group's majority style among the training recordings assigned to it (-1 for an empty group)."""
        return template_styles(assigned, labels[train], n_groups)

    fitted = model.predict([seqs[i] for i in train])
    majority = majority_style(fitted, model.n_templates_)
    whole = model.predict([seqs[i] for i in test])
    comp_fitted = model.predict_components([seqs[i] for i in train])
    comp_major = majority_style(comp_fitted, model.n_components_)
    comp_whole = model.predict_components([seqs[i] for i in test])
    print(f"{model.n_components_} components (homogeneity on the fitted recordings "
          f"{homogeneity_score(labels[train], comp_fitted):.3f}); {np.mean(comp_major[comp_whole] == labels[test]):.0%} "
          f"of the held-out recordings go to a component of their style's majority")
    # the same under the fitted q(Theta) itself (the bound's L_nk), against the law of a new recording above
    comp_fitted_law = np.argmax(model._loglik([seqs[i] for i in test], law="fitted") + np.log(model.weights_), axis=1)
    print(f"  under the fitted q(Theta) instead of the law of a new recording (docs/math.md §16.3): "
          f"{np.mean(comp_major[comp_fitted_law] == labels[test]):.0%}")
    # what the missed recordings are like: their fastest joint velocity against their style's training recordings'
    peak = np.array([np.max(np.abs(s[:, 7:]), axis=0) for s in seqs])  # (N, 7): the demonstrations' velocities, rad/s
    for j in np.flatnonzero(comp_major[comp_whole] != labels[test]):
        i, style = test[j], labels[test[j]]
        ratio = np.max(peak[i] / peak[train[labels[train] == style]].max(axis=0))
        print(f"  missed: recording {i} (style {style}, {len(seqs[i])} frames) -> a component of style "
              f"{comp_major[comp_whole[j]]}; its peak joint speed is {ratio:.1f}x its style's fastest training "
              f"recording's (in the joint where that ratio is largest)")
    print(f"{model.n_templates_} templates from {len(train)} recordings, {np.mean(majority[fitted] == labels[train]):.0%} "
          f"of which are in a template of their own style's majority; {len(test)} held out "
          f"({np.mean(majority[whole] == labels[test]):.0%} of them recognised as their style from the whole "
          f"recording)")
    # the unsupervised peer: k-means with as many clusters on the resampled recordings, held-out recordings to the
    # nearest centroid, each cluster named by its training members' majority style
    from sklearn.cluster import KMeans

    from bench_clustering import resampled

    F = resampled(seqs, 100).reshape(len(seqs), -1)
    km = KMeans(model.n_templates_, n_init=10, random_state=args.seed).fit(F[train])
    km_major = majority_style(km.labels_, model.n_templates_)
    print(f"peer, k-means with {model.n_templates_} clusters on the resampled recordings: "
          f"{np.mean(km_major[km.predict(F[test])] == labels[test]):.0%} of the held-out recordings recognised")
    # the templates' shape laws (docs/math.md §18): the whole recording, its duration known
    shape_whole = np.argmax(model.recognize_proba([seqs[i] for i in test]), axis=1)
    own = style_templates(fitted, labels[train])  # each style's template
    print(f"under the templates' shape laws: {np.mean(majority[shape_whole] == labels[test]):.0%} of the held-out "
          f"recordings recognised as their style from the whole recording "
          f"(the templates' ceiling: {np.mean(np.isin(labels[test], majority)):.0%} of them have a style some "
          f"template is named by); {np.mean(own[labels[test]] == shape_whole):.0%} given their style's template")
    fractions = [1.0] if model.time_base == "phase" else args.fractions
    print(f"{'prefix':>7s} {'frames (median)':>16s} {'same template as whole':>23s} {'style recognised':>17s} "
          f"{'shape law: same':>16s} {'style':>6s} {'its template':>13s}")
    for f in args.fractions:
        prefixes = [seqs[i][: max(2, int(round(f * len(seqs[i]))))] for i in test]
        if f in fractions:
            pred = model.predict(prefixes)
            lgssm = f"{np.mean(pred == whole):23.0%} {np.mean(majority[pred] == labels[test]):17.0%}"
        else:  # a phase-indexed LGSSM scores whole movements only
            lgssm = f"{'':23s} {'':17s}"
        shape = np.argmax(model.recognize_proba(prefixes, ended=False), axis=1)  # the duration unknown
        print(f"{f:7.0%} {np.median([len(p) for p in prefixes]):16.0f} {lgssm} {np.mean(shape == shape_whole):16.0%} "
              f"{np.mean(majority[shape] == labels[test]):6.0%} {np.mean(own[labels[test]] == shape):13.0%}",
              flush=True)


if __name__ == "__main__":
    main()
