"""An experiment: the streaming recogniser (``model.recognizer()``, docs/math.md §17) on held-out demonstrations.

The split is that of ``prefix_recognition.py``: a seeded permutation of the shipped demonstrations, fitted on its
first two thirds. Every held-out recording is streamed frame by frame through the recogniser; after 10 %, 20 %,
... of its frames the script prints how often the most probable template's training members' majority style is
the recording's style (the "style recognised" rate), how often it is the recording's style's template, the one
holding most of that style's training recordings ("its template": a template that joins two styles is right for
both; ``template_rule.style_templates``), and how often the template equals the one chosen from the whole
recording. For a phase-indexed model the last rows also give the posterior once the end is known
(``finish()``, which is ``predict_proba`` of the whole recording). Then, from 50 % of each recording, it compares
the predicted rest of the movement under the most probable template (the conditional mean of the remaining
frames) with that template's unconditioned mean (``sample(noise=False)``, at its own duration, the last posture
held), by RMS error against the true rest in recorded units. Run::

    python benchmarks/experiments/streaming_recognition.py                          # time-indexed, quick fit
    python benchmarks/experiments/streaming_recognition.py --learner phase
    python benchmarks/experiments/streaming_recognition.py --learner phase --no-velocity-columns
    python benchmarks/experiments/streaming_recognition.py --mu-refine-iter 0
    python benchmarks/experiments/streaming_recognition.py --model saved.npz        # a model fitted on the split
    python benchmarks/experiments/streaming_recognition.py --model saved.npz --exact-rest   # the exact mean
    python benchmarks/experiments/streaming_recognition.py --model saved.npz --templates 9  # its tree cut at 9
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



def fit(seqs, learner, max_iter, mu_refine_iter, seed, velocities_per_movement=True):
    from balero.learn import LEARNERS, BayesianLGSSMMixture

    # the phase learner as `balero learn` runs it, velocities per movement (or, as prefix_recognition.py, not)
    extra = dict(velocity_columns=range(7, 14)) if learner == "phase" and velocities_per_movement else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return BayesianLGSSMMixture(n_components=20, max_iter=max_iter, mu_refine_iter=mu_refine_iter,
                                    random_state=seed, **LEARNERS[learner], **extra).fit(seqs)


def stream(model, seq, fractions, law="shape", every=0, exact_rest=False):
    """(posteriors (len(fractions), n_templates) after each fraction, the full (T, n_templates) path,
    the recogniser at 50 % of the frames... returned as the predicted rest there (T - t50, V) and t50).
    ``exact_rest``: the shape laws' exact conditional mean instead of the coarsened one (docs/math.md §18.4)."""
    rec = model.recognizer(law=law, **({"coarsening": None} if exact_rest and law == "shape" else {}))
    T = len(seq)
    stops = {max(1, int(round(f * T))): i for i, f in enumerate(fractions)}
    out = np.zeros((len(fractions), rec.n_templates))
    path = np.full((T, rec.n_templates), np.nan)
    t_half = max(1, int(round(0.5 * T)))
    rest = None
    for t in range(T):
        if law == "shape" and not (every and t % every == 0) and t + 1 not in stops and t + 1 != t_half:
            rec.update(seq[t], posterior=False)  # the weights integrated out only where the posterior is read
            continue
        path[t] = rec.update(seq[t])
        if t + 1 in stops:
            out[stops[t + 1]] = path[t]
        if t + 1 == t_half:
            k = rec.most_likely_template()
            rest = (k, rec.predict_rest(T - t_half)[k])
    finished = rec.finish()
    return out, path, finished, t_half, rest


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8,
                                                                       0.9, 1.0])
    parser.add_argument("--learner", default="time")
    parser.add_argument("--max-iter", type=int, default=40)
    parser.add_argument("--mu-refine-iter", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-velocity-columns", action="store_true",
                        help="fit the phase learner without velocity_columns (as prefix_recognition.py does)")
    parser.add_argument("--model", help="a model saved by BayesianLGSSMMixture.save, fitted on this split's training "
                        "part (skips the fit)")
    parser.add_argument("--law", default="shape", choices=("shape", "lgssm"),
                        help="recognise under the templates' shape laws (the default, docs/math.md §18) or their LGSSMs")
    parser.add_argument("--templates", type=int, default=None,
                        help="re-cut the model's merge tree into this many templates before streaming (default: its cut)")
    parser.add_argument("--exact-rest", action="store_true",
                        help="predict the rest by the shape laws' exact conditional mean (coarsening=None)")
    parser.add_argument("--figure", help="write the posterior over templates against time for six held-out "
                        "recordings to this PNG")
    args = parser.parse_args(argv)
    from balero.learn import BayesianLGSSMMixture

    seqs, labels = load("demos")
    train, test = two_thirds_split(len(seqs), args.seed)  # prefix_recognition.py's split
    if args.model:
        model = BayesianLGSSMMixture.load(args.model)
    else:
        model = fit([seqs[i] for i in train], args.learner, args.max_iter, args.mu_refine_iter, args.seed,
                    not args.no_velocity_columns)
    if args.templates is not None:
        model.recut(args.templates)
    if args.law == "shape" and getattr(model, "shape_data_", None) is None:
        # a model saved before balero kept its shape data: the same data, from the split's training recordings
        from balero.learn.shape_law import fit_shape_data

        model.shape_data_ = fit_shape_data([seqs[i] for i in train])
    K = len(model.weights_)
    template_of = getattr(model, "template_of_", np.arange(K))
    # a template's style: the majority style of its training members (the recordings predict() gives it)
    fitted = model.predict([seqs[i] for i in train])
    t_major = template_styles(fitted, labels[train], template_of.max() + 1)
    print(f"{model.time_base}-indexed model: {K} components, {template_of.max() + 1} templates, from {len(train)} "
          f"recordings; {len(test)} held out")
    print(f"recognised under the templates' {'shape laws' if args.law == 'shape' else 'LGSSMs'}")
    # with a figure the first six recordings' posterior is read every fifth frame (the shape law's is not free)
    results = [stream(model, seqs[i], args.fractions, args.law, every=5 if args.figure and n < 6 else 0,
                      exact_rest=args.exact_rest)
               for n, i in enumerate(test)]
    P = np.stack([r[0] for r in results])  # (n_test, n_fractions, n_templates)
    whole = P[:, -1].argmax(axis=1)
    own = style_templates(fitted, labels[train])[labels[test]]  # each held-out recording's style's template
    print(f"{'prefix':>7s} {'same template as at 100 %':>26s} {'style recognised':>17s} {'its template':>13s}")
    for j, f in enumerate(args.fractions):
        pred = P[:, j].argmax(axis=1)
        print(f"{f:7.0%} {np.mean(pred == whole):26.1%} {np.mean(t_major[pred] == labels[test]):17.1%} "
              f"{np.mean(pred == own):13.1%}")
    fin = np.stack([r[2] for r in results]).argmax(axis=1)
    print(f"{'ended':>7s} {np.mean(fin == whole):26.1%} {np.mean(t_major[fin] == labels[test]):17.1%} "
          f"{np.mean(fin == own):13.1%}   (finish(): the end known, = predict_proba of the whole recording)")
    better, ratios, better_shape = [], [], []
    law = model.shape_law() if args.law == "shape" else None
    for i, (_, _, _, t_half, (k, rest)) in zip(test, results):
        true_rest = seqs[i][t_half:]
        mean, _ = model.sample(1, component=int(np.nonzero(template_of == k)[0][0]), noise=False)
        mean = mean[0]
        idx = np.minimum(np.arange(t_half, len(seqs[i])), len(mean) - 1)  # the last posture held
        rms_cond = np.sqrt(np.mean((rest - true_rest) ** 2))
        rms_mean = np.sqrt(np.mean((mean[idx] - true_rest) ** 2))
        better.append(rms_cond < rms_mean)
        ratios.append(rms_cond / rms_mean)
        if law is not None:  # the shape law's own unconditioned mean (its prediction before any frame)
            from balero.learn import shape_law as sl

            own = sl.predict_rest(law, sl.initial_stats(law), len(seqs[i]), [k])[0][t_half:]
            better_shape.append(rms_cond < np.sqrt(np.mean((own - true_rest) ** 2)))
    print(f"rest of the movement from 50 %: the conditional mean is closer (RMS) than the template's mean for "
          f"{np.mean(better):.1%} of the held-out recordings (median RMS ratio {np.median(ratios):.2f})")
    if better_shape:
        print(f"  and closer than the template's shape-law mean for {np.mean(better_shape):.1%}")
    if args.figure:
        from balero.plots import plot_recognition

        shown = range(min(6, len(test)))
        names = [f"T{j} ({t_major[j]})" for j in range(t_major.size)]
        def held(path):  # the posterior held between the frames where it was read
            read = np.where(~np.isnan(path[:, 0]), np.arange(len(path)), 0)
            return path[np.maximum.accumulate(read)]

        plot_recognition([held(results[n][1]) for n in shown], args.figure, sample_rate=200.0, template_names=names,
                         titles=[f"held-out recording of style {labels[test[n]]}" for n in shown])
        print(f"wrote {args.figure}")

if __name__ == "__main__":
    main()
