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


def replanning_means(templates):
    """Means over templates of the re-planning figures (``balero.study.replanning.replanning_summary``), or None
    without re-planning."""
    entries = [t["replanning"] for t in templates if t.get("replanning")]
    if not entries:
        return None

    def mean(*keys):
        values = []
        for e in entries:
            for key in keys:
                e = e[key]
            values.append(e)
        return float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")

    return {
        "open_loop_catch_rate_mean": mean("open_loop_catch_rate"),
        "replanned_catch_rate_mean": mean("replanned_catch_rate"),
        "replanned_without_correction_catch_rate_mean": mean("replanned_without_correction_catch_rate"),
        "noisy_sensor_wrong_arm_open_loop_catch_rate_mean": mean("noisy_sensor_wrong_arm", "open_loop_catch_rate"),
        "noisy_sensor_wrong_arm_replanned_catch_rate_mean": mean("noisy_sensor_wrong_arm", "replanned_catch_rate"),
        "push_open_loop_catch_rate_mean": mean("push", "open_loop_catch_rate"),
        "push_replanned_catch_rate_mean": mean("push", "replanned_catch_rate"),
        "paper_open_loop_catch_rate_mean": mean("paper", "open_loop_catch_rate"),
        "paper_replanned_catch_rate_mean": mean("paper", "replanned_catch_rate"),
        # how typical the re-planned movements stay: the median over templates of their median |eps| against
        # a prior draw's
        "eps_norm_replanned_to_prior": float(np.nanmedian([e["eps_norm_replanned_median"] / e["eps_norm_prior_median"]
                                                           for e in entries])),
        "update_seconds_max": float(np.nanmax([e["update_seconds_max"] for e in entries])),
        "paper_limit_repairs": int(sum(e["paper"]["limit_repairs"] for e in entries)),
        "paper_refused_open_loop": int(sum(e["paper"]["refused_open_loop"] for e in entries)),
        "paper_n_rollouts": int(sum(e["paper"]["n_rollouts"] for e in entries)),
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
        **(replanning_bars(report["replanning"]) if report.get("replanning") else {}),
    }


def replanning_bars(means):
    """Issue 23's bars on the re-planned movements (the real-time bars are measured by benchmarks/bench_replan.py)."""
    return {
        "replanned_catch_rate_at_least_0.95": means["replanned_catch_rate_mean"] >= 0.95 - 1e-9,
        "replanned_noisy_sensor_wrong_arm_at_least_0.85":
            means["noisy_sensor_wrong_arm_replanned_catch_rate_mean"] >= 0.85 - 1e-9,
        "paper_samples_replanned_at_least_0.5": means["paper_replanned_catch_rate_mean"] >= 0.5 - 1e-9,
        "replanned_eps_norm_within_20_percent_of_prior": abs(means["eps_norm_replanned_to_prior"] - 1.0) <= 0.2,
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
    from balero.sim.recognizer_system import recognize_movement

    for i in shown:  # read every fifth frame (25 ms at 200 Hz): the shape laws' posterior is not free (math.md §18.5)
        posteriors.append(recognize_movement(library.model, dataset.sequences[i], every=5))
    return posteriors, titles


def summary_markdown(report, confusion_table) -> str:
    """The human-readable summary (``summary.md``); ``confusion_table`` None when the data have no labels."""
    labelled = report["ari"] is not None
    # purity alone rewards splitting a style: homogeneity and completeness say which way a partition is off
    # (reports written before them have neither)
    split_figures = (f", homogeneity {report['homogeneity']:.3f}, completeness {report['completeness']:.3f}"
                     if report.get("homogeneity") is not None else "")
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
           f"purity {report['purity']:.3f}{split_figures}." if labelled else "."),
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
        "The posterior over templates while recordings unfold (`model.recognizer()`, the templates' shape laws, "
        "docs/math.md §18):",
        "",
        "![recognition](figures/recognition.png)",
        "",
        *replanning_table(report),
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


def replanning_table(report) -> list[str]:
    """The summary's section on re-planned movements; [] without re-planning."""
    if not report.get("replanning"):
        return []
    m = report["replanning"]
    lines = ["## Re-planned from the ball seen", "",
             "Each catch-conditioned movement executed open loop and re-planned from the ball it sees "
             "(`balero.replanning`, docs/conditioning.md §5) on the same draw: ideal sensor; a sensor 4 mm and "
             "0.05 m/s off, 25 ms late at 100 Hz, with the controller's link masses 5 % heavy; a push of 0.006 N s on "
             "the ball halfway through; and re-planned without the correction. Then as many movements drawn the "
             "paper's way, open loop and re-planned. |eps|: median whitened norm, re-planned / planned / a prior "
             "draw's; noise: median whitened change of the state noise; change: median RMS change of the planned "
             "angles.", "",
             "| template | open loop | re-planned | w/o correction | noisy+wrong arm open / re-planned | "
             "push open / re-planned | paper open / re-planned | abs(eps) | noise | change rad | slowest update ms |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in report["templates"]:
        r = t.get("replanning")
        if not r:
            continue
        lines.append(
            f"| T{t['template']} | {r['open_loop_catch_rate']:.2f} | {r['replanned_catch_rate']:.2f} | "
            f"{r['replanned_without_correction_catch_rate']:.2f} | "
            f"{r['noisy_sensor_wrong_arm']['open_loop_catch_rate']:.2f} / "
            f"{r['noisy_sensor_wrong_arm']['replanned_catch_rate']:.2f} | {r['push']['open_loop_catch_rate']:.2f} / "
            f"{r['push']['replanned_catch_rate']:.2f} | {r['paper']['open_loop_catch_rate']:.2f} / "
            f"{r['paper']['replanned_catch_rate']:.2f} | {r['eps_norm_replanned_median']:.2f} / "
            f"{r['eps_norm_planned_median']:.2f} / {r['eps_norm_prior_median']:.2f} | "
            f"{r['noise_change_norm_median']:.2f} | "
            f"{r['angle_change_rms_median']:.3f} | {1e3 * r['update_seconds_max']:.0f} |")
    lines += ["", f"Means over templates: open loop **{m['open_loop_catch_rate_mean']:.2f}**, re-planned "
              f"**{m['replanned_catch_rate_mean']:.2f}** (without the correction "
              f"{m['replanned_without_correction_catch_rate_mean']:.2f}); noisy sensor and wrong arm "
              f"{m['noisy_sensor_wrong_arm_open_loop_catch_rate_mean']:.2f} / "
              f"**{m['noisy_sensor_wrong_arm_replanned_catch_rate_mean']:.2f}**; push "
              f"{m['push_open_loop_catch_rate_mean']:.2f} / {m['push_replanned_catch_rate_mean']:.2f}; the paper's "
              f"samples {m['paper_open_loop_catch_rate_mean']:.2f} / **{m['paper_replanned_catch_rate_mean']:.2f}** "
              f"(of {m['paper_n_rollouts']} paper draws, {m['paper_refused_open_loop']} pass a joint "
              f"limit and are refused open loop; re-planned, {m['paper_limit_repairs']} were first brought "
              f"inside the limits). Re-planned |eps| / a prior draw's: {m['eps_norm_replanned_to_prior']:.2f}.", ""]
    return lines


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
