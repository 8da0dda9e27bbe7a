"""Figures of the study (matplotlib, headless Agg backend).

Every function takes plain arrays, writes one PNG atomically and returns its path, so the figures can be made
from a saved report as well as from a live study.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from balero.atomic import atomic_write  # noqa: E402


def _save(fig, path) -> Path:
    path = Path(path)
    try:
        with atomic_write(path) as f:
            fig.savefig(f, format="png", dpi=110, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _grid(n):
    cols = min(n, 3 if n <= 9 else 4)
    rows = int(np.ceil(n / cols))
    return rows, cols


def plot_template_cup_paths(cup_paths, templates, path, *, titles=None, max_per_template=25):
    """Cup paths of each template's member demonstrations, in 3D (like the paper's Figure 2).

    Args:
        cup_paths: list of (T_i, 3) cup positions (in m, world frame: x forward, y sideways, z up).
        templates: (n_demos,) template of each demonstration.
        path: PNG file to write.
        titles: optional per-template titles.
        max_per_template: at most this many paths drawn per template.
    """
    templates = np.asarray(templates)
    ids = np.unique(templates)
    rows, cols = _grid(len(ids))
    fig = plt.figure(figsize=(4.2 * cols, 3.8 * rows))
    for i, k in enumerate(ids):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        for n in np.flatnonzero(templates == k)[:max_per_template]:
            p = np.asarray(cup_paths[n]) - np.asarray(cup_paths[n])[0]
            ax.plot(p[:, 0], p[:, 1], p[:, 2], lw=0.8, alpha=0.7)
        ax.set_title(titles[i] if titles is not None else f"template {k} ({np.sum(templates == k)} demos)",
                     fontsize=9)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("y [m]", fontsize=7)
        ax.set_zlabel("z [m]", fontsize=7)
        ax.tick_params(labelsize=6)
    fig.suptitle("cup paths of member demonstrations, relative to the start")
    return _save(fig, path)


def plot_recorded_vs_generated(recorded, generated, sample_rate, path, *, dim_names, title=""):
    """Recorded member demonstrations against movements generated from their template (like Figure 3).

    Args:
        recorded: list of (T_i, D) member demonstrations (grey).
        generated: list of (T, D) generated movements (colour; the first is drawn bold).
        sample_rate: in Hz.
        path: PNG file to write.
        dim_names: D names; the figure shows all D dimensions in a grid.
        title: figure title.
    """
    D = len(dim_names)
    cols = 2 if D > 7 else 1
    rows = int(np.ceil(D / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 1.25 * rows + 1), sharex=True, squeeze=False)
    for d in range(D):
        ax = axes[d % rows, d // rows]
        for x in recorded:
            ax.plot(np.arange(len(x)) / sample_rate, np.asarray(x)[:, d], color="0.6", lw=0.6)
        for i, x in enumerate(generated):
            ax.plot(np.arange(len(x)) / sample_rate, np.asarray(x)[:, d], color=f"C{i % 10}",
                    lw=1.6 if i == 0 else 0.9)
        ax.set_ylabel(dim_names[d], fontsize=7, rotation=0, ha="right")
        ax.tick_params(labelsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title or "recorded (grey) vs generated (colour)")
    return _save(fig, path)


def plot_catch_rates(with_correction, without_correction, path, *, labels=None):
    """Bar chart of the catch rate per template, with and without the Jacobian-transpose correction."""
    k = np.arange(len(with_correction))
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * len(k), 3.2))
    ax.bar(k - 0.2, with_correction, width=0.4, label="with correction")
    ax.bar(k + 0.2, without_correction, width=0.4, label="without correction")
    ax.set_xticks(k, labels if labels is not None else [f"T{i}" for i in k], fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("catch rate")
    ax.axhline(0.8, color="k", lw=0.6, ls=":")
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("generated movements executed on the simulated arm")
    return _save(fig, path)


def plot_lower_bound(lower_bounds, path, *, restarts=None, phase_switches=None):
    """The variational lower bound over iterations of the best run (and the selection bound of every restart).

    ``phase_switches`` (indices into ``lower_bounds``) mark where the free-mu_t refinement starts; restarts are
    compared by the bound just before it (``selection_bound``), which is what the right panel shows.
    """
    fig, axes = plt.subplots(1, 2 if restarts else 1, figsize=(10 if restarts else 5.5, 3.2), squeeze=False)
    ax = axes[0, 0]
    lb = np.asarray(lower_bounds, float)
    ax.plot(np.arange(1, len(lb) + 1), lb)
    for i in phase_switches or []:
        ax.axvline(i + 1, color="0.6", ls="--", lw=0.8)
        ax.annotate("mu_t refined", (i + 1, lb[i]), fontsize=7, ha="right", va="bottom")
    ax.set_xlabel("iteration")
    ax.set_ylabel("lower bound F [nats]")
    ax.set_title("best run")
    if restarts:
        ax = axes[0, 1]
        ks = [r["n_components"] for r in restarts]
        fs = [r.get("selection_bound", r["lower_bound"]) for r in restarts]
        ax.scatter(ks, fs, c=[r["n_templates"] for r in restarts], cmap="viridis")
        for k, f, r in zip(ks, fs, restarts):
            ax.annotate(str(r["n_templates"]), (k, f), fontsize=7)
        ax.set_xlabel("initial components K")
        ax.set_ylabel("F at the end of template selection")
        ax.set_title("restarts (label: components kept)")
    return _save(fig, path)


def plot_confusion(confusion, path, *, style_names=None):
    """Heat map of style (rows) against template (columns) counts."""
    confusion = np.asarray(confusion)
    fig, ax = plt.subplots(figsize=(1.5 + 0.5 * confusion.shape[1], 1.2 + 0.4 * confusion.shape[0]))
    ax.imshow(confusion, cmap="Blues")
    for (s, k), c in np.ndenumerate(confusion):
        if c:
            ax.text(k, s, str(c), ha="center", va="center", fontsize=7)
    ax.set_xticks(range(confusion.shape[1]), [f"T{k}" for k in range(confusion.shape[1])], fontsize=7)
    ax.set_yticks(range(confusion.shape[0]),
                  style_names if style_names is not None else [f"S{s}" for s in range(confusion.shape[0])],
                  fontsize=7)
    ax.set_xlabel("template")
    ax.set_ylabel("presenter style")
    return _save(fig, path)


def plot_template_tree(model, path, *, component_labels=None):
    """The merge tree over the model's components as a dendrogram (docs/math.md §16), the automatic cut's level
    (separation 1) dashed and the library's cut coloured: leaves of one template share a colour."""
    from scipy.cluster.hierarchy import dendrogram

    tree = model.template_tree_
    K = tree.n_components
    fig, ax = plt.subplots(figsize=(max(4.0, 0.45 * K + 2), 3.2))
    if K == 1 or not tree.grouped:
        ax.text(0.5, 0.5, "every component is a template (no merge tree)" if K > 1 else "one component",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return _save(fig, path)
    templates = model.template_of_
    colours = plt.get_cmap("tab10")
    leaf_template = {k: int(templates[k]) for k in range(K)}
    node_template = dict(leaf_template)
    for i, (a, b) in enumerate(tree.linkage[:, :2].astype(int)):
        ta, tb = node_template[a], node_template[b]
        node_template[K + i] = ta if ta == tb else -1
    labels = component_labels or [f"c{k} (T{templates[k]})" for k in range(K)]
    dendrogram(tree.linkage, ax=ax, labels=labels, leaf_rotation=90, leaf_font_size=7,
               link_color_func=lambda node: (matplotlib.colors.to_hex(colours(node_template[node] % 10))
                                             if node_template[node] >= 0 else "0.55"))
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_ylabel("separation (running max)")
    ax.set_title(f"merge tree: {K} components, {model.n_templates_} templates (automatic cut at 1, dashed)",
                 fontsize=9)
    return _save(fig, path)


def plot_recognition(posteriors, path, *, sample_rate, titles=None, template_names=None, max_templates=6):
    """The posterior over templates against time while each movement unfolds (``model.recognizer()``).

    Args:
        posteriors: list of (T_i, n_templates) arrays, the posterior after every frame of one recording each.
        path: the PNG to write.
        sample_rate: the recordings' rate (Hz), for the time axis (s).
        titles: optional title per recording (its style, say).
        template_names: optional name per template for the legend (default "T<k>").
        max_templates: the templates drawn per recording: those of highest peak posterior.
    """
    n = len(posteriors)
    rows, cols = _grid(n)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.4 * rows), squeeze=False, sharey=True)
    for i, P in enumerate(posteriors):
        ax = axes.flat[i]
        P = np.asarray(P)
        t = np.arange(1, P.shape[0] + 1) / float(sample_rate)
        for k in np.argsort(-P.max(axis=0))[:max_templates]:
            name = template_names[k] if template_names is not None else f"T{k}"
            ax.plot(t, P[:, k], lw=1.2, label=name)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("time (s)", fontsize=8)
        if titles is not None:
            ax.set_title(str(titles[i]), fontsize=8)
        ax.legend(fontsize=6, loc="center right")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes[0, 0].set_ylabel("posterior", fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
