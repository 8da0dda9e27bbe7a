"""An experiment: the template rule's movement view built on the shape laws (docs/bound-analysis.md §13.2).

The merge tree's movement view compares two groups' mean movements in standard errors of an isotropic spread
(``balero.learn.templates``). This script rewrites the stored tree inputs of ``template_rule.py`` with the
members' shape-law weights (docs/math.md §18.1) whitened by their pooled spread within components (a factor
analyser keeping ``--share`` of it), so that the same rule and the same procedure judge the variant::

    python benchmarks/experiments/shape_movement_view.py shape.npz
    python benchmarks/template_rule.py --configurations hold30=benchmarks/template_rule_measurements.npz shape=shape.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from template_rule import MEASUREMENTS, load, load_measurements  # noqa: E402


def main(argv=None):
    from balero.learn import shape_law as sl
    from balero.learn.templates import movement_summaries

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", help="measurements file to write")
    parser.add_argument("--measurements", default=str(MEASUREMENTS))
    parser.add_argument("--share", type=float, default=sl.VARIANCE_KEPT)
    args = parser.parse_args(argv)
    stored = {}
    for name, m in load_measurements(Path(args.measurements)).items():
        seqs, labels = load(name)
        if not np.array_equal(np.asarray(labels), m["truth"]):
            raise SystemExit(f"{name}: the stored labels are not this data set's")
        data = sl.fit_shape_data(seqs)
        members, K = m["labels"], int(m["n_components"])
        flat = data.weights.reshape(len(seqs), -1)
        means = np.zeros((K, flat.shape[1]))
        for k in np.unique(members):
            means[k] = flat[members == k].mean(axis=0)
        dof = len(seqs) - np.unique(members).size
        dev, dof = (flat - means[members], dof) if dof >= 2 else (flat - flat.mean(axis=0), len(seqs) - 1)
        U, psi = sl._factor_analysis(dev, dof, 0, args.share)
        values, vectors = np.linalg.eigh(U @ U.T + np.diag(psi))
        whitened = flat @ (vectors * values ** -0.5) @ vectors.T
        stored.update({f"{name}/{k}": v for k, v in m.items()})
        stored[f"{name}/means"], stored[f"{name}/sums_of_squares"] = movement_summaries(whitened, members, K)
        print(f"{name}: {len(seqs)} recordings, {K} components, {U.shape[1]} factors", flush=True)
    np.savez_compressed(args.out, **stored)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
