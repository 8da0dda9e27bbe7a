"""The template rule's two constants, chosen by leave-one-data-set-out (docs/bound-analysis.md §12).

balero's templates are groups of the bound's components, cut from a merge tree by one rule
(:mod:`balero.learn.templates`): two groups are one template while their dynamics separation is below
``DYNAMICS_THRESHOLD`` and their movement separation below ``MOVEMENT_THRESHOLD``. This script fixes the two
numbers by a stated procedure instead of by eye:

1. ``--measure``: fit the components of every data set once, with one frozen configuration (the estimator's
   defaults, ``random_state=0``), and store what the tree is built from (the components' L_nk, weights, members,
   mean movements and their members' squared deviations) with the true labels in ``template_rule_measurements.npz``
   beside this script. Nothing here depends on the thresholds: the tree is rebuilt for each candidate pair.
2. ``--choose`` (the default): on a log grid of both thresholds, the ARI of the automatic cut on every data set;
   the pair chosen for a collection of data sets is the one with the highest mean ARI over them, ties broken
   towards the middle of the tied region (the tied grid point closest, in log coordinates, to the tied points'
   median). Leave-one-data-set-out: for each data set, the pair chosen on the others and the held-out set's ARI
   under it. The shipped constants are the pair chosen on all of them; ``tests/learn/test_templates.py`` recomputes
   it from the committed measurements.

The data sets: the shipped demonstrations (9 styles); stress subsets of them (one style alone, two sets of three
styles); sktime's BasicMotions (4 activities, 6-D), GunPoint (2 movements, 1-D) and JapaneseVowels (9 speakers,
12-D; a numerical stress test), which ship inside the sktime wheel.

Run::

    python benchmarks/template_rule.py --measure            # fits every data set (136-2,357 s a fit, two at a time)
    python benchmarks/template_rule.py --measure --datasets demos basic_motions
    python benchmarks/template_rule.py                      # the leave-one-data-set-out choice (seconds)
    python benchmarks/template_rule.py --movement-scale pair    # the same under the earlier movement scale
    python benchmarks/template_rule.py --configurations pooled=benchmarks/template_rule_measurements.npz \
        pair=benchmarks/template_rule_measurements.npz:pair  # the two scales judged by the same procedure
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from sklearn.metrics import adjusted_rand_score

MEASUREMENTS = Path(__file__).with_name("template_rule_measurements.npz")

DYNAMICS_GRID = np.round(np.geomspace(0.02, 5.0, 17), 4)
"""Candidate dynamics thresholds (nats per frame per observed dimension), log-spaced."""
MOVEMENT_GRID = np.round(np.geomspace(0.25, 8.0, 16), 4)
"""Candidate movement thresholds (member spreads), log-spaced."""

SUBSETS = {"demos-one-style": (0,), "demos-three-styles": (0, 3, 6), "demos-three-styles-b": (1, 4, 7)}
SPLITS = {"demos-two-thirds": 0}
"""Seeded two-thirds splits of the shipped demonstrations (the seed of the permutation): the training part of
``benchmarks/experiments/prefix_recognition.py``'s held-out split, so that the rule is chosen with fewer recordings
per style as well."""
DATASETS = ("demos", *SUBSETS, *SPLITS, "basic_motions", "gunpoint", "japanese_vowels")


def two_thirds_split(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train, test) indices of a seeded split of n recordings: the first two thirds of a permutation, the rest."""
    order = np.random.default_rng(seed).permutation(n)
    return order[: 2 * n // 3], order[2 * n // 3:]


def style_templates(assigned: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(n_styles,) each style's template: the one holding most of its recordings (``assigned``: their templates).

    A held-out recording given its style's template is recognised as the library holds its movement, whether or
    not that template also holds another style; the template's majority style, the other reading, also counts
    against the recogniser every recording of a style the cut joined to a larger one (which ARI already counts)."""
    return np.array([np.bincount(assigned[labels == s]).argmax() if np.any(labels == s) else -1
                     for s in range(int(labels.max()) + 1)])


def template_styles(assigned: np.ndarray, labels: np.ndarray, n_templates: int) -> np.ndarray:
    """(n_templates,) each template's majority style among the recordings ``assigned`` to it (-1 for an empty one):
    :func:`style_templates` the other way round."""
    return np.array([np.bincount(labels[assigned == k], minlength=int(labels.max()) + 1).argmax()
                     if np.any(assigned == k) else -1 for k in range(n_templates)])


def load(name):
    """(sequences, labels) of a data set (the subsets are styles of the shipped demonstrations)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_clustering import load as load_set

    if name in SUBSETS:
        seqs, labels = load_set("demos")
        keep = np.flatnonzero(np.isin(labels, SUBSETS[name]))
        return [seqs[i] for i in keep], labels[keep]
    if name in SPLITS:
        seqs, labels = load_set("demos")
        keep, _ = two_thirds_split(len(seqs), SPLITS[name])
        return [seqs[i] for i in keep], labels[keep]
    return load_set(name)


def measure(names, path=MEASUREMENTS, jobs=1, **options):
    """Fit each data set's components with the frozen configuration (``options`` override the estimator's
    defaults, e.g. ``hidden_dim``) and store the tree's inputs (module docstring)."""
    from balero.learn import BayesianLGSSMMixture

    stored = dict(np.load(path, allow_pickle=False)) if path.exists() else {}
    for name in names:
        seqs, labels = load(name)
        t0 = time.perf_counter()
        # the frozen configuration: the estimator's defaults; the refinement does not touch the tree's inputs
        model = BayesianLGSSMMixture(random_state=0, n_jobs=jobs, mu_refine_iter=0, **options).fit(seqs)
        inputs = model._template_inputs if model.n_components_ > 1 else None
        seconds = time.perf_counter() - t0
        print(f"{name}: {len(seqs)} sequences, {model.n_components_} components, {seconds:.0f} s", flush=True)
        for key in [k for k in stored if k.startswith(name + "/")]:
            del stored[key]
        stored[f"{name}/truth"] = np.asarray(labels)
        stored[f"{name}/n_components"] = np.array(model.n_components_)
        if inputs is not None:
            for key, value in inputs.items():
                if value is not None:
                    stored[f"{name}/{key}"] = np.asarray(value)
        np.savez_compressed(path, **stored)


def load_measurements(path=MEASUREMENTS) -> dict:
    """{data set: dict of its stored arrays}."""
    with np.load(path, allow_pickle=False) as npz:
        out: dict = {}
        for key in npz.files:
            name, field = key.split("/", 1)
            out.setdefault(name, {})[field] = npz[key]
    return out


def stored_tree(m: dict, **thresholds):
    """The merge tree of one data set's stored inputs (``thresholds``: the two constants, default the shipped)."""
    from balero.learn.templates import merge_tree_from_summaries

    return merge_tree_from_summaries(m["L"], m["frames"], int(m["obs_dim"]), m["weights"], m["labels"], m["means"],
                                     m["sums_of_squares"], movement_scale=m.get("movement_scale", "pooled"),
                                     **thresholds)


def automatic_labels(m: dict, dynamics_threshold: float, movement_threshold: float) -> np.ndarray:
    """Each sequence's template under the automatic cut with the given thresholds."""
    from balero.learn.templates import automatic_n_templates, cut_at

    if int(m["n_components"]) == 1:
        return np.zeros(m["truth"].size, dtype=int)
    tree = stored_tree(m, dynamics_threshold=dynamics_threshold, movement_threshold=movement_threshold)
    return cut_at(tree, automatic_n_templates(tree))[m["labels"]]


def ari_table(measurements: dict) -> dict:
    """{data set: (len(DYNAMICS_GRID), len(MOVEMENT_GRID)) ARI of the automatic cut}."""
    return {name: np.array([[adjusted_rand_score(m["truth"], automatic_labels(m, d, v)) for v in MOVEMENT_GRID]
                            for d in DYNAMICS_GRID])
            for name, m in measurements.items()}


def choose(table: dict, names) -> tuple[float, float, float]:
    """(dynamics threshold, movement threshold, mean ARI over ``names``): the procedure of the module docstring."""
    mean = np.mean([table[n] for n in names], axis=0)
    tied = np.argwhere(mean >= mean.max() - 1e-12)
    middle = np.median(tied, axis=0)
    i, j = tied[np.argmin(np.sum((tied - middle) ** 2, axis=1))]
    return float(DYNAMICS_GRID[i]), float(MOVEMENT_GRID[j]), float(mean[i, j])


def leave_one_out(table: dict):
    """[(held-out set, dynamics, movement, its ARI under them)] and the choice on all sets."""
    names = sorted(table)
    rows = []
    for held in names if len(names) > 1 else []:  # leaving out the only data set leaves nothing to choose on
        d, v, _ = choose(table, [n for n in names if n != held])
        i, j = int(np.flatnonzero(DYNAMICS_GRID == d)[0]), int(np.flatnonzero(MOVEMENT_GRID == v)[0])
        rows.append((held, d, v, float(table[held][i, j])))
    return rows, choose(table, names)


def joint_leave_one_out(tables: dict):
    """Leave-one-data-set-out over configurations and both constants at once. ``tables``: {configuration:
    ari_table of its measurements}, on the same data sets. For each held-out set, the (configuration, dynamics,
    movement) of the highest mean ARI on the other sets (ties: the configuration listed first, then
    :func:`choose`'s rule), and the held-out set's ARI under it. Returns (rows, the choice on all sets)."""
    names = sorted(set.intersection(*(set(t) for t in tables.values())))

    def best(on):
        choices = [(config, *choose(table, on)) for config, table in tables.items()]
        return max(choices, key=lambda c: (c[3], -list(tables).index(c[0])))

    rows = []
    for held in names:
        config, d, v, _ = best([n for n in names if n != held])
        i, j = int(np.flatnonzero(DYNAMICS_GRID == d)[0]), int(np.flatnonzero(MOVEMENT_GRID == v)[0])
        rows.append((held, config, d, v, float(tables[config][held][i, j])))
    return rows, best(names)


def print_configurations(specs):
    """--configurations NAME=FILE ...: each configuration's own leave-one-data-set-out, then the joint one."""
    tables = {}
    for spec in specs:
        name, _, path = spec.partition("=")
        path, _, scale = path.partition(":")  # FILE:pair scales movements by the pair's own spread (MOVEMENT_SCALES)
        measurements = load_measurements(Path(path))
        for m in measurements.values():
            m["movement_scale"] = scale or "pooled"
        tables[name] = ari_table(measurements)
    common = sorted(set.intersection(*(set(t) for t in tables.values())))
    tables = {c: {n: t[n] for n in common} for c, t in tables.items()}
    print(f"data sets measured in every configuration: {', '.join(common)}")
    own = {}
    for config, table in tables.items():
        rows, (d, v, mean) = leave_one_out(table)
        own[config] = float(np.mean([r[3] for r in rows]))
        print(f"{config:>12s}: leave-one-data-set-out mean ARI {own[config]:.3f}; on all sets "
              f"{mean:.3f} at dynamics {d:.4g}, movement {v:.4g}")
    # the configuration is judged as the constants are: by how its rule does on data sets it was not chosen on
    print(f"the configuration whose rule generalises best (its own leave-one-data-set-out): "
          f"{max(own, key=own.get)}")
    rows, (config, d, v, mean) = joint_leave_one_out(tables)
    print(f"{'held-out data set':22s} {'configuration':>13s} {'dynamics':>9s} {'movement':>9s} {'held-out ARI':>12s}")
    for held, c, dh, vh, ari in rows:
        print(f"{held:22s} {c:>13s} {dh:9.4g} {vh:9.4g} {ari:12.3f}")
    print(f"joint leave-one-data-set-out mean ARI: {np.mean([r[4] for r in rows]):.3f}; chosen on all sets: {config}, "
          f"dynamics {d:.4g}, movement {v:.4g} (mean ARI {mean:.3f})")


def shipped_table(measurements: dict, dynamics_threshold=None, movement_threshold=None):
    """Per data set, under the shipped constants (or the two given): [(name, true K, components, templates found,
    ARI, NMI, homogeneity, completeness, ARI of the tree cut at the true K or None)]."""
    from sklearn.metrics import completeness_score, homogeneity_score, normalized_mutual_info_score

    from balero.learn.templates import DYNAMICS_THRESHOLD, MOVEMENT_THRESHOLD, cut_at

    d = DYNAMICS_THRESHOLD if dynamics_threshold is None else dynamics_threshold
    v = MOVEMENT_THRESHOLD if movement_threshold is None else movement_threshold

    rows = []
    for name in sorted(measurements):
        m = measurements[name]
        truth = m["truth"]
        K_true, n_comp = len(np.unique(truth)), int(m["n_components"])
        pred = automatic_labels(m, d, v)
        told = None
        if 1 < n_comp and K_true <= n_comp:
            tree = stored_tree(m, dynamics_threshold=d, movement_threshold=v)
            told = adjusted_rand_score(truth, cut_at(tree, K_true)[m["labels"]])
        elif K_true == n_comp:
            told = adjusted_rand_score(truth, np.zeros_like(truth))
        rows.append((name, K_true, n_comp, len(np.unique(pred)), adjusted_rand_score(truth, pred),
                     normalized_mutual_info_score(truth, pred), homogeneity_score(truth, pred),
                     completeness_score(truth, pred), told))
    return rows


def print_trees(measurements: dict, **thresholds):
    """Each data set's merge tree under the shipped constants (or ``thresholds``): per merge, the two views, and
    whether the members of the two groups it joins are mostly of one class ("same") or not."""
    for name in sorted(measurements):
        m = measurements[name]
        K = int(m["n_components"])
        if K == 1:
            print(f"{name}: one component")
            continue
        truth, members = m["truth"], m["labels"]
        tree = stored_tree(m, **thresholds)
        print(f"{name}: {K} components with {', '.join(map(str, np.bincount(members, minlength=K)))} members")
        nodes = {k: [k] for k in range(K)}
        for i, (a, b) in enumerate(tree.linkage[:, :2].astype(int)):
            majority = [np.bincount(truth[np.isin(members, nodes[n])]).argmax() if np.isin(members, nodes[n]).any()
                        else -1 for n in (a, b)]
            nodes[K + i] = nodes[a] + nodes[b]
            same = "same" if majority[0] == majority[1] else "    "
            print(f"  merge {i + 1:2d} -> {K - i - 1:2d} templates  {same}  dynamics {tree.dynamics[i]:7.3f}  "
                  f"movement {tree.movement[i]:6.3f}  separation {tree.separations[i]:6.3f}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--measure", action="store_true", help="fit the data sets and store the tree's inputs")
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--hidden-dim", type=int, default=None,
                        help="--measure with this hidden_dim instead of the estimator's default")
    parser.add_argument("--hold-assignments", type=int, default=None,
                        help="--measure with this hold_assignments instead of the estimator's default")
    parser.add_argument("--init-params", default=None,
                        help="--measure from this start (init_params, e.g. kmeans10) instead of the estimator's default")
    parser.add_argument("--trees", action="store_true", help="also print each data set's merges and their views")
    parser.add_argument("--measurements", type=Path, default=MEASUREMENTS,
                        help="the measurements file (default: the committed one beside this script)")
    parser.add_argument("--merge", type=Path, nargs="+", default=[],
                        help="measurement files (from --measure --measurements FILE) to merge into --measurements")
    parser.add_argument("--movement-scale", default="pooled",
                        help="the movement view's scale, one of balero.learn.templates.MOVEMENT_SCALES (default: "
                        "%(default)s; 'pair' is the earlier rule)")
    parser.add_argument("--constants", type=float, nargs=2, default=None, metavar=("DYNAMICS", "MOVEMENT"),
                        help="the per-data-set table under these two constants instead of the shipped (or chosen) "
                        "ones: a held-out data set judged by constants chosen on the others")
    parser.add_argument("--configurations", nargs="+", default=[], metavar="NAME=FILE",
                        help="compare fitting configurations (measurement files, e.g. one per --hidden-dim) by a joint "
                        "leave-one-data-set-out over the configuration and both constants, and stop")
    args = parser.parse_args(argv)
    if args.configurations:
        print_configurations(args.configurations)
        return
    if args.measure:
        options = {name: value for name, value in (("hidden_dim", args.hidden_dim),
                                                   ("hold_assignments", args.hold_assignments),
                                                   ("init_params", args.init_params)) if value is not None}
        measure(args.datasets, path=args.measurements, jobs=args.jobs, **options)
    if args.merge:
        merged = dict(np.load(args.measurements, allow_pickle=False)) if args.measurements.exists() else {}
        for other in args.merge:
            merged.update(dict(np.load(other, allow_pickle=False)))
        np.savez_compressed(args.measurements, **merged)
    from balero.learn.templates import DYNAMICS_THRESHOLD, MOVEMENT_THRESHOLD

    measurements = load_measurements(args.measurements)
    for m in measurements.values():
        m["movement_scale"] = args.movement_scale
    table = ari_table(measurements)
    rows, (d, v, mean) = leave_one_out(table)
    shipped = args.movement_scale == "pooled"  # the shipped constants are the default scale's
    if args.constants is not None:
        shipped, (d, v) = False, args.constants
    if args.trees:
        print_trees(measurements, **({} if shipped else dict(dynamics_threshold=d, movement_threshold=v)))
        print()
    at = "the shipped" if shipped else "the chosen"
    print(f"{'held-out data set':22s} {'dynamics':>9s} {'movement':>9s} {'held-out ARI':>12s} {'ARI at ' + at:>18s}")
    i0 = int(np.argmin(np.abs(DYNAMICS_GRID - (DYNAMICS_THRESHOLD if shipped else d))))
    j0 = int(np.argmin(np.abs(MOVEMENT_GRID - (MOVEMENT_THRESHOLD if shipped else v))))
    for held, dh, vh, ari in rows:
        print(f"{held:22s} {dh:9.4g} {vh:9.4g} {ari:12.3f} {table[held][i0, j0]:18.3f}")
    if rows:
        print(f"leave-one-data-set-out mean ARI: {np.mean([r[3] for r in rows]):.3f}")
    print()
    print(f"{'under ' + at + ' constants':22s} {'K true':>6s} {'comps':>5s} {'K found':>7s} {'ARI':>6s} "
          f"{'NMI':>6s} {'hom':>6s} {'compl':>6s} {'ARI told K':>10s}")
    for name, k_true, n_comp, k_found, ari, nmi, hom, comp, told in shipped_table(
            measurements, *((None, None) if shipped else (d, v))):
        told_text = "n/a" if told is None else f"{told:.3f}"
        print(f"{name:22s} {k_true:6d} {n_comp:5d} {k_found:7d} {ari:6.3f} {nmi:6.3f} {hom:6.3f} {comp:6.3f} "
              f"{told_text:>10s}")
    print(f"chosen on all {len(rows)} data sets: DYNAMICS_THRESHOLD = {d:g}, MOVEMENT_THRESHOLD = {v:g} "
          f"(mean ARI {mean:.3f}); shipped: {DYNAMICS_THRESHOLD:g}, {MOVEMENT_THRESHOLD:g}")


if __name__ == "__main__":
    main()
