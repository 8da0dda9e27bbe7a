"""The report: per-template summaries, the pass bars, figures, ``report.json`` and ``summary.md``."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from balero.atomic import atomic_write


REPORT_FORMAT = "balero-report"
REPORT_VERSION = 1


def catch_rate(results):
    return float(np.mean([bool(r["caught"]) for r in results])) if results else float("nan")


def closest_distance(results):
    d = np.array([r["min_ball_cup_distance"] for r in results], float)
    return float(np.nanmedian(d)) if np.isfinite(d).any() else float("nan")


def conditioning_summary(infos, rollouts_with):
    """How the catch-conditioned movements of one template were found, and how the prediction held in Drake."""
    predicted = np.array([i["predicted_catch"] for i in infos])
    caught = np.array([bool(r["caught"]) for r in rollouts_with])
    return {
        "predicted_catch_rate": float(predicted.mean()),
        "caught_when_predicted": float(caught[predicted].mean()) if predicted.any() else float("nan"),
        "eps_norm_median": float(np.median([i["eps_norm"] for i in infos])),
        "eps0_norm_median": float(np.median([i["eps0_norm"] for i in infos])),
        "forward_rollouts_median": float(np.median([i["rollouts"] for i in infos])),
        "reduced_noise_share": float(np.mean([i["noise_scale"] < 1.0 for i in infos])),
        "seconds_median": float(np.median([i["seconds"] for i in infos])),
    }


def pass_bars(report):
    """The issue's pass bars, evaluated on this run (those about the styles only when there are labels)."""
    labelled = report["n_styles"] is not None
    return {
        **({"templates_equal_styles": report["n_templates"] == report["n_styles"],
            "ari_at_least_0.9": report["ari"] >= 0.9} if labelled else {}),
        "recognition_at_least_0.9_each": all(t["recognition_rate"] >= 0.9 for t in report["templates"]),
        # a tolerance for the float mean: 88 catches of 110 rollouts is 0.8, summed as 0.7999999999999999
        "catch_rate_with_correction_at_least_0.8": report["catch_rate_with_correction_mean"] >= 0.8 - 1e-9,
        "total_time_at_most_30_min": report["timings"]["total"] <= 1800,
    }


def write_figures(out, dataset, library, demo_templates, generated, templates, agreement, plots,
             generated_label="generated"):
    fig_dir = out / "figures"
    files = {}
    titles = [f"T{t['template']}: {t['members']} demos" + (f", mostly {t['majority_style']}" if t["majority_style"]
                                                            else "") for t in templates]
    files["cup_paths"] = plots.plot_template_cup_paths(dataset.cup_paths, demo_templates,
                                                       fig_dir / "template_cup_paths.png", titles=titles)
    for t in templates:
        k = t["template"]
        members = [dataset.sequences[n] for n in library.members[k][:12]]
        files[f"recorded_vs_generated_{k}"] = plots.plot_recorded_vs_generated(
            members, generated[k][:3], library.sample_rate, fig_dir / f"recorded_vs_generated_T{k}.png",
            dim_names=library.obs_names,
            title=f"template {k}: member demonstrations (grey) vs {generated_label} (colour)")
    files["catch_rates"] = plots.plot_catch_rates([t["catch_rate_with_correction"] for t in templates],
                                                  [t["catch_rate_without_correction"] for t in templates],
                                                  fig_dir / "catch_rates.png")
    files["lower_bound"] = plots.plot_lower_bound(library.model.lower_bounds_, fig_dir / "lower_bound.png",
                                                  restarts=library.info.get("restarts") or None,
                                                  phase_switches=list(getattr(library.model, "phase_switches_", [])))
    files["template_tree"] = plots.plot_template_tree(library.model, fig_dir / "template_tree.png")
    posteriors, shown_titles = _recognition_paths(dataset, library)
    files["recognition"] = plots.plot_recognition(posteriors, fig_dir / "recognition.png",
                                                  sample_rate=library.sample_rate, titles=shown_titles)
    if agreement is not None:
        files["confusion"] = plots.plot_confusion(agreement.confusion, fig_dir / "confusion.png",
                                                  style_names=list(dataset.style_names))
    return files


def _recognition_paths(dataset, library, n_shown=6):
    """(posteriors, titles) of the streaming recogniser (docs/math.md §17) over the first recording of up to
    ``n_shown`` styles (the first recordings if unlabelled). The study fits every recording, so these are training
    recordings; ``benchmarks/experiments/streaming_recognition.py`` draws held-out ones."""
    import numpy as np

    labels = getattr(dataset, "labels", None)
    if labels is not None:
        shown = [int(np.flatnonzero(np.asarray(labels) == s)[0]) for s in np.unique(labels)][:n_shown]
        names = list(getattr(dataset, "style_names", []) or [])
        titles = [(names[labels[i]] if labels[i] < len(names) else f"style {labels[i]}") + " (training recording)"
                  for i in shown]
    else:
        shown = list(range(min(n_shown, len(dataset.sequences))))
        titles = [f"recording {i} (training)" for i in shown]
    posteriors = []
    for i in shown:
        recognizer = library.model.recognizer()
        posteriors.append(np.array([recognizer.update(frame) for frame in dataset.sequences[i]]))
    return posteriors, titles


def summary_markdown(report, confusion_table) -> str:
    """The human-readable summary (``summary.md``); ``confusion_table`` None when the data have no labels."""
    labelled = report["ari"] is not None
    lines = [
        "# balero study",
        "",
        f"Data: {report['data']['source']}, {report['data']['n_sequences']} demonstrations, "
        + (f"{report['n_styles']} presenter styles (labels used only for scoring)." if labelled else
           "no labels (no agreement scores)."),
        "",
        f"**{report['n_templates']} templates** found, groups of the bound's {report.get('n_components', '?')} "
        f"components (the lower bound of the kept restart {report['lower_bound']:.1f})"
        + (f"; agreement with the styles: ARI **{report['ari']:.3f}**, NMI **{report['nmi']:.3f}**, "
           f"purity {report['purity']:.3f}." if labelled else "."),
        "",
        "![cup paths](figures/template_cup_paths.png)",
        "",
        *(["## Styles (rows) vs templates (columns)", "", confusion_table, ""] if confusion_table is not None else []),
        "## Templates",
        "",
        "| template | members | mostly | recognised | DTW own / other | predicted | catch w/ corr. | catch w/o | "
        "paper sampling w/ / w/o | closest cm | corr. active s | mean mvt catches | diagnosis |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in report["templates"]:
        cond, paper = t.get("conditioning"), t["paper_sampling"]
        predicted = f"{cond['predicted_catch_rate']:.2f}" if cond else "-"
        lines.append(
            f"| T{t['template']} | {t['members']} | {t['majority_style'] or '-'} | {t['recognition_rate']:.2f} | "
            f"{t['dtw_to_own_members_mean']:.1f} / {t['dtw_to_other_templates_mean']:.1f} | {predicted} | "
            f"{t['catch_rate_with_correction']:.2f} | {t['catch_rate_without_correction']:.2f} | "
            f"{paper['catch_rate_with_correction']:.2f} / {paper['catch_rate_without_correction']:.2f} | "
            f"{100 * t['closest_ball_cup_distance_median_m']:.1f} | "
            f"{t['correction_active_time_mean']:.2f} | {'yes' if t['mean_movement_caught_with_correction'] else 'no'}"
            f" | {t['diagnosis']} |")
    generation = ("movements conditioned on a catch predicted by the ball's forward model (the template as the "
                  "prior, see balero.conditioning; \"predicted\" is the share the search found)"
                  if report.get("generation") == "catch-conditioned" else "movements sampled the paper's way")
    lines += [
        "",
        f"Executed: {generation}. Mean catch rate over templates: "
        f"**{report['catch_rate_with_correction_mean']:.2f}** with the "
        f"Jacobian-transpose correction, **{report['catch_rate_without_correction_mean']:.2f}** without; "
        f"movements sampled the paper's way (h_1 and all noise drawn, executed open loop): "
        f"{report['paper_sampling_catch_rate_with_correction_mean']:.2f} with, "
        f"{report['paper_sampling_catch_rate_without_correction_mean']:.2f} without. "
        "\"closest cm\" is the median, over the rollouts with correction, of the closest the ball centre came to "
        "the cup's inner bottom centre (where a caught ball rests; the opening is 7.5 cm above it); the correction "
        "acts only while the ball is within 3 cm of the opening (\"corr. active s\").",
        "",
        "![catch rates](figures/catch_rates.png) ![lower bound](figures/lower_bound.png)",
        "",
        "![merge tree over the components](figures/template_tree.png)",
        "",
        "The posterior over templates while recordings unfold (`model.recognizer()`, docs/math.md §17):",
        "",
        "![recognition](figures/recognition.png)",
        "",
        "## Bars",
        "",
        *[f"- {name}: {'PASS' if ok else 'FAIL'}" for name, ok in report["bars"].items()],
        "",
        *restarts_table(report.get("restarts") or []),
        "## Where the time went",
        "",
        *[f"- {stage}: {seconds:.1f} s" for stage, seconds in report["timings"].items()],
        "",
    ]
    return "\n".join(lines)


def restarts_table(restarts) -> list[str]:
    """The learner's restarts, the kept one (highest selection bound) in bold; [] when there are none."""
    if not restarts:
        return []
    kept = max(range(len(restarts)), key=lambda i: restarts[i]["selection_bound"])
    lines = ["## Restarts", "",
             "Kept: the highest bound at the end of template selection; only the kept restart is then refined with "
             "free mu_t (the final bound).", "",
             "| K0 | start | templates | selection bound | final bound | rounds | s |", "|---|---|---|---|---|---|---|"]
    for i, r in enumerate(restarts):
        mark = "**" if i == kept else ""
        seconds = f"{r['seconds']:.0f}" if r.get("seconds") is not None else "-"
        final = f"{r['lower_bound']:.1f}" if r.get("refined", True) else "- (not refined)"
        lines.append(f"| {mark}{r['n_components']}{mark} | {r.get('init', '-')} | {r['n_templates']} | "
                     f"{mark}{r['selection_bound']:.1f}{mark} | {final} | {r['n_iter']} | {seconds} |")
    return lines + [""]


def plain_config(config):
    d = asdict(config)
    d["n_components"] = list(d["n_components"])
    return d


def write_text(path, text):
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)
