"""An experiment: what the shape law's predicted rest gets wrong (docs/results.md §8).

On the split of ``prefix_recognition.py``, the true labels as the templates (``shape_law`` of the training two
thirds), each held-out recording is cut at half its frames. Printed: how often the predicted rest
(``predict_rest``), the model's exact conditional mean and the coarsened one balero returns (docs/math.md §18.4), is
closer (RMS, recorded units) than the template's own shape-law mean, over the whole rest, its first quarter and its
second half; and the exact posterior's expected duration against the true one. It first prints the
law's residual autocorrelation and duration spread (docs/math.md §18.1). Run::

    python benchmarks/experiments/rest_prediction.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench_clustering import load  # noqa: E402
from template_rule import two_thirds_split  # noqa: E402


def main():
    from balero.learn import shape_law as sl

    seqs, labels = load("demos")
    train, test = two_thirds_split(len(seqs), 0)
    law = sl.shape_law(sl.fit_shape_data([seqs[i] for i in train]), labels[train], int(labels.max()) + 1)
    found = {}
    for i in test:
        x, k = seqs[i], labels[i]
        T = len(x)
        t = min(max(1, int(round(0.5 * T))), T - 1)  # the cut of rest_coarsening.py and streaming_recognition.py
        stats = sl.prefix_stats(law, (x[:t] - law.mean) / law.scale)
        mean = sl.predict_rest(law, sl.initial_stats(law), T, [k])[0][t:]
        true = x[t:]

        def rms(a, part=slice(None)):
            return np.sqrt(np.mean((a[part] - true[part]) ** 2))

        quarter, half = slice(0, (T - t) // 4), slice((T - t) // 2, None)
        for name, coarsening in (("exact", None), ("coarsened", sl.COARSENING)):
            cond = sl.predict_rest(law, stats, T - t, [k], coarsening=coarsening)[0]
            found.setdefault(name, []).append([rms(cond, p) < rms(mean, p) for p in (slice(None), quarter, half)])
        found.setdefault("ratio", []).append(np.exp(sl.template_loglik(law, stats)[1][k]) @ law.durations / T)
    spacing = np.median(np.diff(np.log(law.durations)))
    print(f"the law: the residuals' lag-1 autocorrelation per column {law.rho.min():.2f}-{law.rho.max():.2f}; log "
          f"duration spread within a style {law.duration_sd:.3f}, candidates {spacing:.3f} apart in log duration")
    print(f"{len(test)} held-out recordings, cut at half, under their own style's shape law:")
    for name in ("exact", "coarsened"):
        closer, first, late = np.mean(found[name], axis=0)
        print(f"  the {name} conditional mean is closer than the template's mean for {closer:.0%} (first quarter of "
              f"the rest {first:.0%}, second half {late:.0%})")
    q1, med, q3 = np.percentile(found["ratio"], [25, 50, 75])
    print(f"  expected duration / true duration: median {med:.3f} (quartiles {q1:.3f}, {q3:.3f})")


if __name__ == "__main__":
    main()
