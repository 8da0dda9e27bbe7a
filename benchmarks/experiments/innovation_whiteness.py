"""An experiment: are a fitted template's one-step prediction errors white, or do a recording's frames repeat
each other's evidence?

If the frames of a recording were correlated beyond what its template models, its whitened innovations (the
Kalman filter's one-step prediction errors under the template's generative LGSSM, docs/math.md §10) would be
autocorrelated, and 1/tau (tau the integrated autocorrelation time) would be the fraction of its frames that are
independent evidence: a principled likelihood power. This fits ``BayesianLGSSMMixture`` (``LEARNERS[--learner]``,
``--likelihood-power``) on a data set of ``benchmarks/bench_clustering.py``, filters every sequence under its
template, and prints the median over sequences of tau (mean over dimensions; lags summed while the
autocorrelation exceeds 0.05). Run::

    python benchmarks/experiments/innovation_whiteness.py --dataset basic_motions --hidden-dim 6
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load  # noqa: E402


def innovations(p, v):
    """(T, V) whitened one-step prediction errors of ``v`` (standardised units) under the LGSSM ``p``."""
    A, B, mu = p["A"], p["B"], p["mu"]
    Q, R = np.diag(p["var_H"]), np.diag(p["var_V"])
    mean, P = p["m1"].copy(), np.diag(p["var_1"])
    out = []
    for t in range(len(v)):
        if t > 0:
            mean = A @ mean + (mu[t] if t < len(mu) else 0.0)
            P = A @ P @ A.T + Q
        S = B @ P @ B.T + R
        e = v[t] - B @ mean
        out.append(np.linalg.solve(np.linalg.cholesky(S), e))
        gain = np.linalg.solve(S, B @ P).T
        mean, P = mean + gain @ e, P - gain @ B @ P
    return np.array(out)


def integrated_time(x, threshold=0.05):
    x = x - x.mean()
    n = len(x)
    ac = np.correlate(x, x, "full")[n - 1:] / max(x @ x, 1e-300)
    tau = 1.0
    for k in range(1, n // 3):
        if ac[k] < threshold:
            break
        tau += 2.0 * ac[k]
    return tau


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", default="basic_motions")
    parser.add_argument("--hidden-dim", type=int, default=6)
    parser.add_argument("--learner", default="time")
    parser.add_argument("--likelihood-power", type=float, default=1.0)
    args = parser.parse_args(argv)
    from balero.learn import LEARNERS, BayesianLGSSMMixture

    seqs, _ = load(args.dataset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = BayesianLGSSMMixture(hidden_dim=args.hidden_dim, random_state=0, **{
            **LEARNERS[args.learner], "likelihood_power": args.likelihood_power}).fit(seqs)
    z = model.predict(seqs)
    taus = []
    for n, seq in enumerate(seqs):
        p = model.generative_parameters(z[n])
        e = innovations(p, (seq - p["mean"]) / p["scale"])
        taus.append(np.mean([integrated_time(e[:, d]) for d in range(e.shape[1])]))
    print(f"{args.dataset}: {model.n_templates_} templates, likelihood_power {args.likelihood_power:g}; integrated "
          f"autocorrelation time of the innovations: median {np.median(taus):.2f}, 90th percentile "
          f"{np.percentile(taus, 90):.2f} frames")


if __name__ == "__main__":
    main()
