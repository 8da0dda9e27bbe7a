"""An experiment: predictors of the rest of a held-out recording from half of it, against the template's mean.

On the split of ``prefix_recognition.py`` with a model fitted on its two thirds (``--model``, optionally re-cut with
``--templates``), each held-out recording is cut at half its frames and its template chosen under the shape laws
from that half (docs/math.md §18). Printed per predictor: how often it is closer (RMS, recorded units) to the true
rest than the template's unconditioned mean (its first component's ``sample(noise=False)``, the last posture held:
the baseline of ``streaming_recognition.py``), and the median RMS ratio. The predictors:

- the shape laws' coarsened conditional mean at several ``alpha`` (``predict_rest``; alpha = 3 is balero's);
- the same with the duration mixed by its prior (truncated to the durations still possible), and with the true
  duration (an oracle): does the duration limit the prediction?
- the template's mean plus the last frame's offset from it, decaying geometrically (the shape law's own AR(1)
  coefficient per column, and fixed rates);
- balero's prediction faded into the template's mean, w_j = exp(-j / (lambda t)) j frames after the t seen
  (``rest_fade.py`` judges lambda as ``rest_coarsening.py`` judged alpha);
- the shape laws with more bases per dimension (``--bases``), refitted on the model's templates.

Then the share closer per tenth of the rest. docs/results.md §8 reads it. Run::

    python benchmarks/experiments/prefix_recognition.py --save MODEL          # the defaults' fit on the split
    python benchmarks/experiments/rest_alternatives.py --model MODEL --templates 9 --bases 25 40
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load  # noqa: E402
from template_rule import two_thirds_split  # noqa: E402


def single_duration(law, c):
    """``law`` with its candidate c as the only duration."""
    return law._replace(durations=law.durations[c:c + 1], log_duration_prior=np.zeros((law.n_templates, 1)))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", required=True, help="a model saved by BayesianLGSSMMixture.save, fitted on the "
                        "split's training two thirds (prefix_recognition.py --save)")
    parser.add_argument("--templates", type=int, default=None, help="re-cut its tree into this many templates")
    parser.add_argument("--bases", type=int, nargs="*", default=[], help="also refit the shape laws with these "
                        "numbers of bases per dimension")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    from balero.learn import BayesianLGSSMMixture
    from balero.learn import shape_law as sl

    seqs, labels = load("demos")
    train, test = two_thirds_split(len(seqs), args.seed)
    model = BayesianLGSSMMixture.load(args.model)
    if args.templates is not None:
        model.recut(args.templates)
    law = model.shape_law()
    first_component = [int(np.nonzero(model.template_of_ == k)[0][0]) for k in range(law.n_templates)]
    groups = model.predict([seqs[i] for i in train])
    laws = {B: sl.shape_law(sl.fit_shape_data([seqs[i] for i in train], n_basis=B), groups, law.n_templates)
            for B in args.bases}
    ratios, tenths = {}, []
    for i in test:
        x = seqs[i]
        T = len(x)
        t = max(1, int(round(0.5 * T)))
        Z = (x - law.mean) / law.scale
        stats = sl.prefix_stats(law, Z[:t])
        k = int(np.argmax(sl.template_loglik(law, stats)[0] + law.log_weights))
        mean, _ = model.sample(1, component=first_component[k], noise=False)
        mean = mean[0]
        base = mean[np.minimum(np.arange(t, T), len(mean) - 1)]
        true = x[t:]
        preds = {f"coarsened, alpha {a:g}": sl.predict_rest(law, stats, T - t, [k], coarsening=a)[0]
                 for a in (1.0, 3.0, 10.0, 30.0)}
        # one candidate duration at a time, mixed by the truncated prior, or the one nearest the true duration
        alive = np.nonzero(law.durations >= t)[0]
        per = np.array([sl.predict_rest(one, sl.prefix_stats(one, Z[:t]), T - t, [k])[0]
                        for one in (single_duration(law, c) for c in alive)])
        prior = np.exp(law.log_duration_prior[k, alive])
        preds["coarsened, the duration by its prior"] = np.einsum("c,cnv->nv", prior / prior.sum(), per)
        preds["coarsened, the true duration"] = per[np.argmin(np.abs(law.durations[alive] - T))]
        offset = x[t - 1] - mean[min(t - 1, len(mean) - 1)]
        steps = np.arange(1, T - t + 1)[:, None]
        preds["mean + last offset, the law's AR(1)"] = base + offset * law.rho[None] ** steps
        for rate in (0.9, 0.97, 0.99):
            preds[f"mean + last offset, {rate:g} a frame"] = base + offset * rate ** steps
        for lam in (0.1, 0.2, 0.5, 1.0):
            w = np.exp(-steps / (lam * t))
            preds[f"coarsened, faded into the mean, lambda {lam:g}"] = w * preds["coarsened, alpha 3"] + (1 - w) * base
        for B, other in laws.items():
            Zb = (x - other.mean) / other.scale
            sb = sl.prefix_stats(other, Zb[:t])
            kb = int(np.argmax(sl.template_loglik(other, sb)[0] + other.log_weights))
            preds[f"coarsened, {B} bases"] = sl.predict_rest(other, sb, T - t, [kb])[0]

        def rms(a, part=slice(None)):
            return np.sqrt(np.mean((a[part] - true[part]) ** 2))

        for name, p in preds.items():
            ratios.setdefault(name, []).append(rms(p) / rms(base))
        edges = np.linspace(0, T - t, 11).astype(int)
        balero = preds["coarsened, alpha 3"]
        tenths.append([rms(balero, slice(a, b)) < rms(base, slice(a, b)) for a, b in zip(edges[:-1], edges[1:])])
    print(f"{len(test)} held-out recordings, {law.n_templates} templates; the rest from 50 % against the template's "
          "mean:")
    for name, r in ratios.items():
        r = np.array(r)
        print(f"  {name:46s} closer for {np.mean(r < 1):6.1%}, median RMS ratio {np.median(r):.3f}")
    print("balero's (alpha 3) closer per tenth of the rest: "
          + " ".join(f"{v:.0%}" for v in np.mean(tenths, axis=0)))


if __name__ == "__main__":
    main()
