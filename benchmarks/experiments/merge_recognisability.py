"""An experiment: can the templates' shape laws tell apart the two groups that each merge of the tree joins?

For every merge of a data set's merge tree (the committed measurements of ``benchmarks/template_rule.py``, the
shipped rule), each member of the two groups is left out, the shape laws (docs/math.md §18) of the partition at
that step are fitted to the other recordings, and the member's whole recording is scored under its own group's law
and the other's. Printed per merge: how many members their own group's law explains better (a member fitted alone
in its component has no law when left out and is skipped), the median log-likelihood margin, and the two groups'
classes. docs/bound-analysis.md §14 reads it for two merges that the movement and dynamics views cannot tell apart
(a split style's two halves against two styles). Run::

    python benchmarks/experiments/merge_recognisability.py demos-two-thirds --merges 13
    python benchmarks/experiments/merge_recognisability.py demos-three-styles-b --merges 17
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import template_rule  # noqa: E402


def classes(truth):
    values, counts = np.unique(truth, return_counts=True)
    return "{" + ", ".join(f"{v}: {c}" for v, c in zip(values, counts)) + "}"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset", help="a data set of template_rule.py's measurements")
    parser.add_argument("--merges", type=int, default=None, help="stop after this many merges")
    args = parser.parse_args(argv)
    from balero.learn import shape_law as sl

    m = template_rule.load_measurements()[args.dataset]
    seqs, _ = template_rule.load(args.dataset)
    data = sl.fit_shape_data(seqs)
    truth, members, K = m["truth"], m["labels"], int(m["n_components"])
    tree = template_rule.stored_tree(m)
    nodes, current = {k: [k] for k in range(K)}, set(range(K))
    for step, (a, b) in enumerate(tree.linkage[:, :2].astype(int)):
        if args.merges is not None and step >= args.merges:
            break
        order = sorted(current)
        part = np.empty(len(seqs), dtype=np.int64)
        for g, node in enumerate(order):
            part[np.isin(members, nodes[node])] = g
        A, B = (np.flatnonzero(np.isin(members, nodes[n])) for n in (a, b))
        right, margins = 0, []
        for n in np.concatenate([A, B]):
            keep = np.arange(len(seqs)) != n
            own, other = (order.index(a), order.index(b)) if n in A else (order.index(b), order.index(a))
            used = np.unique(part[keep])
            if own not in used:  # a member fitted alone: no law of its group without it
                continue
            index = {g: j for j, g in enumerate(used)}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                law = sl.shape_law(data._replace(weights=data.weights[keep], log_durations=data.log_durations[keep]),
                                   np.array([index[g] for g in part[keep]]), used.size)
            ll = sl.ended_loglik(law, (np.asarray(seqs[n]) - law.mean) / law.scale)
            margin = float(ll[index[own]] - ll[index[other]])
            margins.append(margin)
            right += margin > 0
        median = f"{np.median(margins):9.1f}" if margins else "      n/a"
        print(f"merge {step + 1:2d}  movement {tree.movement[step]:5.2f}  dynamics {tree.dynamics[step]:5.3f}  "
              f"own law better {right:2d} of {len(margins):2d}  median margin {median}  "
              f"{classes(truth[A])} + {classes(truth[B])}", flush=True)
        nodes[K + step] = nodes[a] + nodes[b]
        current -= {a, b}
        current.add(K + step)


if __name__ == "__main__":
    main()
