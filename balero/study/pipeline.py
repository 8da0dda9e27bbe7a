"""``run_study``: the study as the list of its stages, each a function with a typed result."""

from __future__ import annotations

import json
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from balero.study.config import OUTPUT_MARKER, StudyConfig, check_output_folder, load_dataset, study_data
from balero.study.diagnosis import diagnose
from balero.study.episodes import execute
from balero.study.learning import learn_library
from balero.study.movements import condition_movements, conditioning_config, generate_movements
from balero.study.replanning import replanning_summary
from balero.study.report import (
    REPORT_FORMAT,
    REPORT_VERSION,
    catch_rate,
    closest_distance,
    conditioning_summary,
    pass_bars,
    plain_config,
    replanning_means,
    summary_markdown,
    write_figures,
    write_text,
)


@dataclass
class Learned:
    """The learn stage's result.

    Attributes:
        library: the TemplateLibrary (learned, or loaded from ``config.library``), saved under ``out/library``.
        demo_templates: (N,) the template each demonstration is assigned to.
        agreement: ``balero.evaluation.clustering_agreement`` with the presenter's styles, or None without labels.
    """

    library: object
    demo_templates: np.ndarray
    agreement: object | None


@dataclass
class Generated:
    """The generation (and conditioning) stage's result; every list has one entry per template.

    Attributes:
        paper: the movements sampled the paper's way, each (T, 14) in recorded units.
        means: the noise-free mean movement of each template, (T, 14).
        executed: the movements the study executes: the catch-conditioned ones, else ``paper``.
        conditioning: per template, the search's dicts (``condition_movements``), or None without conditioning.
        recognition: share of ``executed`` the library assigns to its own template.
        recognition_plain: the same for ``paper``.
        resemblances: ``balero.evaluation.resemblance`` of ``executed`` to the demonstrations.
        spreads: ``balero.evaluation.spread`` of ``paper`` against the members (None for a template without).
        plans: per template, what a re-planner starts each catch-conditioned movement from (component, base,
            eps; ``condition_movements``), or None without conditioning.
        paper_plans: per template, movements drawn the paper's way split the same way, for re-planning
            (``balero.study.replanning.paper_plans``), or None without re-planning.
    """

    paper: list
    means: list
    executed: list
    conditioning: list | None
    recognition: list
    recognition_plain: list
    resemblances: list
    spreads: list
    plans: list | None = None
    paper_plans: list | None = None


@dataclass
class Executed:
    """The execution stage's result: ``results[i]`` (a ``run_episode`` dict) is the episode of ``index[i]``, a
    (template, kind, correction) triple with kind one of "sample", "paper", "mean", "member"; ``replan_results[i]``
    the re-planning episode of ``replan_index[i]``, a (template, kind, world, replanned, correction) tuple
    (``balero.study.replanning.replan_tasks``); ``replay_files`` the Meshcat replays recorded on the way (one per
    template, ``replay_tasks``), or None."""

    index: list
    results: list
    replan_index: list = None
    replan_results: list = None
    replay_files: list = None

    def pick_replanned(self, template, kind, world, replanned, correction) -> list:
        """The results of one template's re-planning episodes of that kind, world, re-planning and correction."""
        key = (template, kind, world, replanned, correction)
        return [r for i, r in zip(self.replan_index or [], self.replan_results or []) if i == key]

    def pick(self, template, kind, correction=None) -> list:
        """The results of one template's episodes of ``kind`` (with ``correction`` if given)."""
        return [r for (k, kd, c), r in zip(self.index, self.results)
                if k == template and kd == kind and (correction is None or c == correction)]


def _prepare_output(config: StudyConfig) -> Path:
    """Check ``config.out`` (never someone else's files), create it and mark it as a balero output."""
    if config.catch_conditioning:
        conditioning_config(config.conditioning)  # bad options fail now, not after the learning
    out = check_output_folder(config.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / OUTPUT_MARKER).write_text("written by balero run; balero may replace what is in this folder\n")
    return out


def learn_stage(config: StudyConfig, dataset, out: Path) -> Learned:
    """Learn the library (or load ``config.library`` and assign the demonstrations to it), save it under
    ``out/library``, and score its partition against the styles."""
    from balero.evaluation import clustering_agreement

    if config.library is not None:
        from balero.library import TemplateLibrary

        library = TemplateLibrary.load(config.library)
        library.members = [np.flatnonzero(library.model.predict(dataset.sequences) == k).tolist()
                           for k in range(library.n_templates)]
    else:
        library = learn_library(dataset, config, verbose=1 if config.progress else 0)
    library.save(out / "library")
    demo_templates = library.model.predict(dataset.sequences)
    agreement = (clustering_agreement(np.asarray(dataset.labels), demo_templates)
                 if dataset.labels is not None else None)
    return Learned(library=library, demo_templates=demo_templates, agreement=agreement)


def generate_stage(config: StudyConfig, dataset, learned: Learned, out: Path) -> Generated:
    """Sample each template the paper's way (seeds spawned from ``config.seed``), condition its movements on a
    predicted catch when ``config.catch_conditioning``, and score what will be executed."""
    from balero.evaluation import recognition_rate, resemblance, spread

    library, n_templates = learned.library, learned.library.n_templates
    rng_seeds = np.random.SeedSequence(config.seed).spawn(n_templates)
    paper, means = [], []
    for k in range(n_templates):
        g, m = generate_movements(library, k, config.n_rollouts, int(rng_seeds[k].generate_state(1)[0]))
        paper.append(g)
        means.append(m)
    conditioning = plans = paper_plans = None
    executed = paper
    if config.catch_conditioning:
        executed, conditioning, plans = condition_movements(out / "library", n_templates, config.n_rollouts,
                                                            config.seed, options=config.conditioning,
                                                            jobs=config.jobs, progress=config.progress)
        if config.replanning:
            from balero.study.replanning import paper_plans as draw_paper_plans

            paper_plans = [draw_paper_plans(library, k, config.n_rollouts, config.seed) for k in range(n_templates)]
    scale = np.std(np.concatenate(dataset.sequences), axis=0)
    recognition, resemblances, recognition_plain = [], [], []
    for k in range(n_templates):
        recognition.append(recognition_rate(library.model, np.stack(executed[k]), k))
        recognition_plain.append(recognition_rate(library.model, np.stack(paper[k]), k)
                                 if config.catch_conditioning else recognition[-1])
        resemblances.append(resemblance(executed[k], dataset.sequences, learned.demo_templates, k, scale=scale))
    spreads = [spread(paper[k], means[k], [dataset.sequences[n] for n in library.members[k]])
               if library.members[k] else None for k in range(n_templates)]
    return Generated(paper=paper, means=means, executed=executed, conditioning=conditioning,
                     recognition=recognition, recognition_plain=recognition_plain, resemblances=resemblances,
                     spreads=spreads, plans=plans, paper_plans=paper_plans)


def _times_of(config: StudyConfig, library, x):
    """Episode times (s) of a movement: ``config.lead_in`` of hold, then the template's frames."""
    return config.lead_in + np.arange(len(x)) * (1.0 / library.sample_rate)


def execute_stage(config: StudyConfig, dataset, learned: Learned, generated: Generated,
                  out: Path | None = None) -> Executed:
    """Every movement on the arm in Drake, with and without the correction: the executed ones, the paper's
    samples too when conditioning, the noise-free means, and a few member recordings (with the correction); and,
    when re-planning, the re-planning episodes of ``balero.study.replanning.replan_tasks`` (of the library saved
    under ``out``). With ``config.replays`` (and ``out``), the episodes that ``replay_tasks`` names are recorded
    as they run: a replay is one of the study's own episodes, not a second run of it."""
    library = learned.library
    tasks, index = [], []

    def add(k, kind, x, i, corrections=(True, False)):
        for corr in corrections:
            tasks.append((_times_of(config, library, x), x, corr, i, None))
            index.append((k, kind, corr))

    for k in range(library.n_templates):
        for i, x in enumerate(generated.executed[k]):
            add(k, "sample", x, i)
        if config.catch_conditioning:
            for i, x in enumerate(generated.paper[k]):
                add(k, "paper", x, i)
        add(k, "mean", generated.means[k], 0)
        # Member recordings replayed as references, with the correction as for the generated movements: if
        # these miss, the recordings themselves are not precise enough to catch open loop (a diagnosis).
        for n in library.members[k][: config.n_member_replays]:
            add(k, "member", dataset.sequences[n], 0, corrections=(True,))
    replan_index, replan = [], []  # replan[i]: the task of replan_index[i], or the plain task that is its episode
    if generated.plans is not None and generated.paper_plans is not None:
        from balero.study.movements import _library_fingerprint
        from balero.study.replanning import replan_tasks

        fingerprint = _library_fingerprint(out / "library")
        for k in range(library.n_templates):
            samples = [j for j, key in enumerate(index) if key == (k, "sample", True)]
            for kind, plans in (("conditioned", generated.plans[k]), ("paper", generated.paper_plans[k])):
                more, more_index = replan_tasks(out / "library", fingerprint, k, plans, kind, config.lead_in,
                                                config.replan, seed=0)
                for task, key in zip(more, more_index):
                    # A catch-conditioned movement open loop in the ideal world, with the correction, is the
                    # study's own sample episode of it (the same movement, seed and world): run it once.
                    same = key == (k, "conditioned", "ideal", False, True)
                    replan.append(samples[task["seed"]] if same else task)
                replan_index += more_index
    replay_files = None
    if config.replays and out is not None:
        replay_files = _record_replays_in(tasks, index, replan, replan_index, config, learned, generated, out)
    own = [task for task in replan if not isinstance(task, int)]
    results = execute(tasks + own, config.jobs, progress=config.progress)
    n_plain = len(index)
    own_results = iter(results[n_plain:])
    replan_results = [results[task] if isinstance(task, int) else next(own_results) for task in replan]
    return Executed(index=index, results=results[:n_plain], replan_index=replan_index,
                    replan_results=replan_results, replay_files=replay_files)


def _record_replays_in(tasks, index, replan, replan_index, config, learned, generated, out) -> list[str]:
    """Give the episodes among the plain ``tasks`` (named by ``index``) and the re-planning ones (``replan``,
    named by ``replan_index``) that ``replay_tasks`` would run again a replay to record; returns the files."""
    files, captions = _replay_captions(config, learned, generated, out)
    for k, (path, caption) in enumerate(zip(files, captions)):
        if replan_index:
            # the re-planned episode of the template's first catch-conditioned movement, ideal world
            at = next(i for i, key in enumerate(replan_index)
                      if key == (k, "conditioned", "ideal", True, True) and replan[i]["seed"] == 0)
            replan[at] = {**replan[at], "record": path, "caption": caption}
        else:
            kind = "sample" if config.catch_conditioning else "mean"
            at = next(i for i, key in enumerate(index) if key == (k, kind, True))
            tasks[at] = tuple(tasks[at][:4]) + (path, caption)
    (out / "replays").mkdir(exist_ok=True)
    return files


def _replay_captions(config: StudyConfig, learned: Learned, generated: Generated, out: Path) -> tuple[list, list]:
    """Per template, the file of its Meshcat replay and the caption's keyword arguments (``replay_caption``)."""
    library = learned.library
    label = "catch-conditioned sample" if config.catch_conditioning else "noise-free mean"
    if generated.plans is not None and generated.paper_plans is not None:
        label = "catch-conditioned sample, re-planned from the ball seen"
    from balero.sim.recognizer_system import recognition_caption, recognize_movement

    files, captions = [], []
    for k in range(library.n_templates):
        shown = generated.executed[k][0] if config.catch_conditioning else generated.means[k]
        # the caption names the template the recogniser (docs/math.md §17) sees in the movement as it unfolds
        recognised = recognition_caption(recognize_movement(library.model, shown), library.sample_rate,
                                         start_time=float(_times_of(config, library, shown)[0]))
        files.append(str(out / "replays" / f"template_{k}.html"))
        captions.append({"template": k, "generation": label, "recognition": recognised})
    return files, captions


def replay_tasks(config: StudyConfig, learned: Learned, generated: Generated, out: Path) -> tuple[list, list]:
    """The episodes to record as Meshcat HTML replays, one per template (its first catch-conditioned movement,
    re-planned when re-planning, or its noise-free mean), as ``execute`` tasks with a file and a caption; and the
    files. ([], []) when ``config.replays`` is off."""
    if not config.replays:
        return [], []
    library = learned.library
    files, captions = _replay_captions(config, learned, generated, out)
    replanned = generated.plans is not None and generated.paper_plans is not None
    if replanned:
        from balero.study.movements import _library_fingerprint
        from balero.study.replanning import replan_tasks

        fingerprint = _library_fingerprint(out / "library")
    tasks = []
    for k, (path, caption) in enumerate(zip(files, captions)):
        if replanned:
            more, _ = replan_tasks(out / "library", fingerprint, k, generated.plans[k][:1], "conditioned",
                                   config.lead_in, config.replan, seed=0)
            task = next(t for t in more if t["replanned"] and t["world"] == "ideal" and t["correction"])
            tasks.append({**task, "record": path, "caption": caption})
        else:
            shown = generated.executed[k][0] if config.catch_conditioning else generated.means[k]
            tasks.append((_times_of(config, library, shown), shown, True, 0, path, caption))
    return tasks, files


def replay_stage(config: StudyConfig, learned: Learned, generated: Generated, out: Path) -> list[str]:
    """Record the replays of ``replay_tasks`` by running their episodes again (the study records them during
    ``execute_stage``; this re-records them, e.g. after a change of the viewer); returns the files ([] when
    ``config.replays`` is off)."""
    tasks, files = replay_tasks(config, learned, generated, out)
    if tasks:
        (out / "replays").mkdir(exist_ok=True)
        execute(tasks, config.jobs, progress=config.progress, desc="meshcat replays")
    return files


def _template_entry(k, config: StudyConfig, dataset, learned: Learned, generated: Generated, executed: Executed,
                    replay_files, out: Path) -> dict:
    """The report's entry of template ``k``."""
    library, agreement = learned.library, learned.agreement
    with_c, without_c = executed.pick(k, "sample", True), executed.pick(k, "sample", False)
    mean_with, mean_without = executed.pick(k, "mean", True)[0], executed.pick(k, "mean", False)[0]
    members = executed.pick(k, "member")
    rate_with, rate_without = catch_rate(with_c), catch_rate(without_c)
    paper_with, paper_without = ((executed.pick(k, "paper", True), executed.pick(k, "paper", False))
                                 if config.catch_conditioning else (with_c, without_c))
    style = int(agreement.style_of_template[k]) if agreement and k < agreement.style_of_template.size else -1
    spread = generated.spreads[k]
    conditioning = generated.conditioning[k] if generated.conditioning else None
    return {
        "template": k,
        "members": len(library.members[k]),
        "member_indices": library.members[k],
        "weight": float(library.model.template_weights_[k]),
        "components": [int(c) for c in library.model.template_components(k)],
        "majority_style": dataset.style_names[style] if style >= 0 else None,
        "recognition_rate": generated.recognition[k],
        "dtw_to_own_members_mean": float(np.mean(generated.resemblances[k].to_own)),
        "dtw_to_other_templates_mean": float(np.mean(generated.resemblances[k].to_other)),
        "dtw_nearest_is_own": generated.resemblances[k].nearest_is_own,
        "n_rollouts": len(with_c),
        "catch_rate_with_correction": rate_with,
        "catch_rate_without_correction": rate_without,
        # how far the misses are (ball centre to the cup's inner bottom centre)
        "closest_ball_cup_distance_median_m": closest_distance(with_c),
        "correction_active_time_mean": float(np.mean([r["correction_active_time"] for r in with_c])),
        "correction_peak_torque_max": float(np.max([np.max(r["correction_peak_torque"]) for r in with_c])),
        "max_tracking_error_median": float(np.nanmedian([r["max_tracking_error"] for r in with_c]))
        if any(np.isfinite(r["max_tracking_error"]) for r in with_c) else float("nan"),
        "mean_movement_caught_with_correction": bool(mean_with["caught"]),
        "mean_movement_caught_without_correction": bool(mean_without["caught"]),
        "member_replays_caught": [bool(r["caught"]) for r in members],
        "simulation_failures": sum(r.get("error") is not None for r in with_c + without_c),
        "sample_spread_rad": spread.samples if spread else float("nan"),
        "member_spread_rad": spread.members if spread else float("nan"),
        "mean_to_member_average_rad": spread.mean_to_member_average if spread else float("nan"),
        "generation": "catch-conditioned" if config.catch_conditioning else "paper",
        "paper_sampling": {
            "n_rollouts": len(paper_with),
            "catch_rate_with_correction": catch_rate(paper_with),
            "catch_rate_without_correction": catch_rate(paper_without),
            "recognition_rate": generated.recognition_plain[k],
            "closest_ball_cup_distance_median_m": closest_distance(paper_with),
        },
        "conditioning": conditioning_summary(conditioning, with_c) if conditioning else None,
        "replanning": (replanning_summary(executed.pick_replanned, k, int(np.size(generated.plans[k][0]["eps"])))
                       if executed.replan_index else None),
        "diagnosis": diagnose(with_c, mean_with, members, rate_with, spread, conditioning=conditioning),
        "replay": os.path.relpath(replay_files[k], out) if replay_files else None,
    }


def report_stage(config: StudyConfig, dataset, learned: Learned, generated: Generated, executed: Executed,
                 replay_files, out: Path, timings: dict) -> dict:
    """The report dict, its figures, ``report.json`` and ``summary.md``; ``timings`` gains "report" and
    "total" (it must hold "start", the study's start on ``time.perf_counter``, which it loses)."""
    from balero import plots

    t0 = time.perf_counter()
    library, agreement = learned.library, learned.agreement
    templates = [_template_entry(k, config, dataset, learned, generated, executed, replay_files, out)
                 for k in range(library.n_templates)]
    figures = write_figures(out, dataset, library, learned.demo_templates, generated.executed, templates, agreement,
                       plots, generated_label="catch-conditioned" if config.catch_conditioning else "generated")
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - timings.pop("start")
    rates_with = [t["catch_rate_with_correction"] for t in templates]
    rates_without = [t["catch_rate_without_correction"] for t in templates]
    report = {
        "format": REPORT_FORMAT,
        "version": REPORT_VERSION,
        "config": plain_config(config),
        "data": {"source": str(config.data or "shipped default"), "n_sequences": len(dataset.sequences),
                 "style_names": list(dataset.style_names), "sample_rate": float(dataset.sample_rate)},
        "n_templates": library.n_templates,
        "n_components": int(library.model.n_components_),
        "n_styles": agreement.n_styles if agreement else None,
        "ari": agreement.ari if agreement else None,
        "nmi": agreement.nmi if agreement else None,
        "purity": agreement.purity if agreement else None,
        "homogeneity": agreement.homogeneity if agreement else None,
        "completeness": agreement.completeness if agreement else None,
        "confusion": agreement.confusion.tolist() if agreement else None,
        "lower_bound": float(library.model.lower_bound_),
        "restarts": library.info.get("restarts", []),
        "templates": templates,
        "generation": "catch-conditioned" if config.catch_conditioning else "paper",
        "catch_rate_with_correction_mean": float(np.mean(rates_with)),
        "catch_rate_without_correction_mean": float(np.mean(rates_without)),
        "paper_sampling_catch_rate_with_correction_mean": float(np.mean(
            [t["paper_sampling"]["catch_rate_with_correction"] for t in templates])),
        "paper_sampling_catch_rate_without_correction_mean": float(np.mean(
            [t["paper_sampling"]["catch_rate_without_correction"] for t in templates])),
        "recognition_rate_mean": float(np.mean(generated.recognition)),
        "replanning": replanning_means(templates),
        "figures": {k: os.path.relpath(v, out) for k, v in figures.items()},
        "timings": timings,
    }
    report["bars"] = pass_bars(report)
    write_text(out / "report.json", json.dumps(report, indent=2))
    write_text(out / "summary.md", summary_markdown(report, agreement.table(dataset.style_names) if agreement
                                                      else None))
    return report


def run_study(config: StudyConfig, dataset=None) -> dict:
    """Run the whole study; writes everything under ``config.out`` and returns the report dict.

    The stages, in order: load, learn, generate (and condition), execute (recording the replays), report; each
    is timed in the report's ``timings``.

    Args:
        config: the settings.
        dataset: the demonstrations, any object with ``sequences``, ``labels``, ``style_names``, ``sample_rate``
            and ``cup_paths`` (as ``balero.demos.load`` returns), or plain ``balero.recordings.Recordings`` with
            the arm's 14 columns; default: loaded from ``config.data`` (with ``config.recordings``). Labels may be
            None: the report then has no agreement figures (``ari``, ``nmi``, ``purity``, ``confusion`` None).
    """
    out = _prepare_output(config)
    log = _Log(config.progress)
    timings = {"start": time.perf_counter()}
    with _timed(timings, "load"):
        dataset = study_data(load_dataset(config.data, **config.recordings) if dataset is None else dataset)
    log(f"loaded {len(dataset.sequences)} demonstrations ("
        + (f"{len(dataset.style_names)} presenter styles" if dataset.labels is not None
           else "no labels: no agreement scores") + f", {dataset.sample_rate:g} Hz)")
    with _timed(timings, "learn"):
        learned = learn_stage(config, dataset, out)
    log(f"learned {learned.library.n_templates} templates in {timings['learn']:.0f} s")
    if learned.agreement is not None:
        log(f"agreement with the presenter's styles: ARI {learned.agreement.ari:.3f}, "
            f"NMI {learned.agreement.nmi:.3f}")
    with _timed(timings, "generate"):
        generated = generate_stage(config, dataset, learned, out)
    with _timed(timings, "execute"):
        executed = execute_stage(config, dataset, learned, generated, out)
    report = report_stage(config, dataset, learned, generated, executed, executed.replay_files or [], out, timings)
    log(f"catch rate with correction {report['catch_rate_with_correction_mean']:.2f}, without "
        f"{report['catch_rate_without_correction_mean']:.2f}; report in {out}")
    return report


@contextmanager
def _timed(timings: dict, stage: str):
    """Record the wall time (s) of the block as ``timings[stage]``."""
    t0 = time.perf_counter()
    yield
    timings[stage] = time.perf_counter() - t0


class _Log:
    def __init__(self, enabled):
        self.enabled = enabled

    def __call__(self, msg):
        if self.enabled:
            tqdm.write(f"[balero] {msg}")
