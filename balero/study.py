"""The whole study of the paper, end to end: demonstrations -> template library -> execution on the arm.

``run_study(StudyConfig(...))`` is what ``balero run`` calls. Stages (each timed in the report):

1. **load** the demonstrations (the shipped default dataset unless told otherwise);
2. **learn** the library: restarts over seeds and initial component counts (the paper's 20..50), H = 35,
   in parallel over restarts, keeping the best lower bound; the learner never sees the style labels;
3. **agreement** of the library's partition with the presenter's style labels (ARI, NMI, confusion table);
4. **generation**: per template, movements sampled the paper's way, and (by default) movements conditioned on
   a catch predicted by the ball's forward model (``balero.conditioning``); recognition by the library, DTW
   resemblance to members;
5. **execution**: each generated movement through template source -> inverse dynamics -> arm in Drake, with
   and without the Jacobian-transpose correction (same movement both ways): the catch-conditioned ones are the
   study's headline figures, the paper-sampled ones are reported beside them; plus the template's noise-free
   mean movement and a few member recordings replayed, to tell *why* a template falls short;
6. **report**: ``report.json``, ``summary.md``, figures and one Meshcat HTML replay per template in ``out``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from balero.atomic import atomic_write
from balero.parallel import parallel_map

REPORT_FORMAT = "balero-report"
REPORT_VERSION = 1


@dataclass
class StudyConfig:
    """Settings of one study run; the defaults reproduce the paper's set-up.

    Attributes:
        data: dataset file (balero.demos format); None uses the shipped default dataset.
        out: output directory (library, report, figures, replays).
        hidden_dim: hidden dimension H of every LGSSM (the paper: 35).
        n_components: initial component counts to restart from (the paper: 20..50).
        n_init: restarts (seeds) per initial component count.
        max_iter: VB iterations per restart in the template-selection phase (the learner then refines the
            templates' mu_t for its ``mu_refine_iter`` rounds). The bound's relative change plateaus near 1e-5
            (ARD precisions keep creeping), so a fixed budget is the practical stop.
        tol: relative convergence tolerance on the lower bound.
        n_rollouts: generated movements per template, each executed with and without correction (this many
            catch-conditioned ones and this many sampled the paper's way).
        catch_conditioning: condition the executed movements on a catch predicted by the internal forward model
            (``balero.conditioning``); False executes only the paper's plain samples.
        conditioning: keyword arguments for ``balero.conditioning.ConditioningConfig``.
        n_member_replays: member recordings per template replayed on the arm (diagnosis).
        lead_in: the arm holds a movement's first posture this long before the movement starts (s). The
            recordings begin only 0.1-0.3 s before movement onset; started from rest that late, the hanging ball
            has not settled and replays of member recordings miss (4/12 caught), while with the demonstrations'
            own hold before the window (about 0.5 s) they all catch (12/12).
        seed: master seed; every random choice of the study derives from it.
        library: an already learned library directory to execute and score instead of learning one.
        jobs: worker processes for restarts and rollouts.
        replays: write one Meshcat HTML replay per template.
        learner_options: extra keyword arguments for BayesianLGSSMMixture.
        recordings: for plain recording files at ``data``, the keyword arguments of
            ``balero.recordings.load_recordings`` (columns, sample_rate, estimate_velocities).
        progress: show progress bars.
    """

    data: str | None = None
    out: str = "balero-out"
    hidden_dim: int = 35
    n_components: tuple[int, ...] = (20, 30, 40, 50)
    n_init: int = 1
    max_iter: int = 150
    tol: float = 1e-6
    n_rollouts: int = 10
    catch_conditioning: bool = True
    conditioning: dict = field(default_factory=dict)
    n_member_replays: int = 2
    lead_in: float = 0.5
    seed: int = 0
    jobs: int = 2
    library: str | None = None
    replays: bool = True
    learner_options: dict = field(default_factory=dict)
    recordings: dict = field(default_factory=dict)
    progress: bool = True

    @classmethod
    def quick(cls, **overrides) -> "StudyConfig":
        """A first look in a few minutes: one restart, fewer iterations, fewer rollouts."""
        base = cls(hidden_dim=35, n_components=(20,), n_init=1, max_iter=40, tol=1e-5, n_rollouts=2,
                   n_member_replays=1, replays=True, learner_options={"mu_refine_iter": 20})
        return replace(base, **overrides)


# ------------------------------------------------------------------------------------------------ stages
def load_dataset(path=None, **recording_options):
    """The demonstrations: the shipped default when ``path`` is None, else balero's dataset file or plain
    recordings at ``path`` (``balero.recordings.load_training_data``, with ``recording_options``)."""
    from balero import demos
    from balero.recordings import load_training_data

    if path is None:
        if any(v not in (None, False) for v in recording_options.values()):
            raise ValueError("the shipped dataset is balero's own file: the plain-recording options apply to --data")
        return demos.load_default()
    return load_training_data(path, **recording_options)


@dataclass
class StudyData:
    """Plain recordings as the study uses them (``study_data``): what ``balero.demos.Demonstrations`` gives it.

    Attributes:
        sequences: N arrays (T_i, 14): the arm's 7 angles (rad) then 7 velocities (rad/s).
        labels: (N,) int labels, or None: then the study reports no agreement (ARI, NMI, confusion).
        style_names: the label names ([] without labels).
        sample_rate: (Hz).
        cup_paths: N arrays (T_i, 3): the cup's path (m, world) by the arm's forward kinematics of the angles.
    """

    sequences: list
    labels: np.ndarray | None
    style_names: list
    sample_rate: float
    cup_paths: list


def study_data(dataset):
    """The dataset as the study needs it: balero's dataset as it is; plain recordings when they hold the arm's
    14 columns in its order (the study executes every template on the arm), with cup paths computed from the
    angles.

    Raises:
        ValueError: plain recordings without the arm's columns, saying what is missing.
    """
    from balero.recordings import Recordings, missing_arm_columns

    if not isinstance(dataset, Recordings):
        return dataset
    problem = missing_arm_columns(dataset.columns)
    if problem:
        raise ValueError(f"the study executes templates on balero's arm: {problem}. Pick and order them with "
                         "--columns (and --estimate-velocities when the files hold only the 7 angles); "
                         "`balero learn` learns from any columns")
    from balero.sim.kinematics import cup_poses

    return StudyData(sequences=dataset.sequences, labels=dataset.labels, style_names=list(dataset.label_names),
                     sample_rate=dataset.sample_rate, cup_paths=[cup_poses(s[:, :7])[0] for s in dataset.sequences])


def learn_library(dataset, config: StudyConfig, *, verbose=1):
    """Fit the mixture on the dataset's sequences and wrap it as a TemplateLibrary.

    The labels are never used unless ``config.learner_options`` passes them as ``init_params`` (``balero learn
    --init-from-labels``); the study itself never does.
    """
    from balero.learn import BayesianLGSSMMixture
    from balero.library import TemplateLibrary

    model = BayesianLGSSMMixture(
        n_components=tuple(config.n_components) if len(config.n_components) > 1 else config.n_components[0],
        hidden_dim=config.hidden_dim,
        n_init=config.n_init,
        max_iter=config.max_iter,
        tol=config.tol,
        random_state=config.seed,
        n_jobs=config.jobs,
        verbose=verbose,
        **config.learner_options,
    )
    model.fit(dataset.sequences)
    info = {
        "data": str(config.data or "shipped default"),
        "n_sequences": len(dataset.sequences),
        "hidden_dim": config.hidden_dim,
        "n_components": list(config.n_components),
        "restarts": _restarts(model),
    }
    names = getattr(dataset, "columns", None)  # plain recordings name their columns; balero's dataset is the arm's
    return TemplateLibrary.from_fit(model, dataset.sequences, sample_rate=dataset.sample_rate, info=info,
                                    **({"obs_names": tuple(names)} if names is not None else {}))


def _restarts(model):
    from balero.library import to_jsonable

    return to_jsonable(getattr(model, "restarts_", []))


def generate_movements(library, template, n, seed):
    """``n`` movements sampled from ``template`` and its noise-free mean, each (T, obs_dim)."""
    X, _ = library.sample(n, component=template, random_state=np.random.default_rng(seed), noise=True)
    mean, _ = library.sample(1, component=template, random_state=np.random.default_rng(seed), noise=False)
    return list(X), mean[0]


# --------------------------------------------------------------------------------------------- execution
_RESULT_FIELDS = ("duration", "caught", "catch_time", "min_ball_cup_distance", "max_tracking_error", "max_torque",
                  "correction_active_time", "correction_peak_torque", "realtime_factor")


def _rollout(task):
    """Worker: one episode of a 14-dim joint trajectory. Returns the result fields as plain values.

    ``task`` is ``(times, x, correction, seed, record)``, optionally followed by the keyword arguments of
    ``balero.sim.meshcat_tools.replay_caption`` (template, generation) for the caption of the replay at ``record``.
    """
    from balero.sim import simulate_episode
    from balero.sim.reference_checks import ImplausibleReferenceError

    times, x, correction, seed, record, *caption = task
    try:
        result = simulate_episode((times, x), correction=correction, seed=seed, record=record,
                                  meshcat=_worker_meshcat() if record else None)
        if record and caption:
            from balero.sim.meshcat_tools import replay_caption, set_caption

            set_caption(record, replay_caption(result, **caption[0]))
    except (RuntimeError, ImplausibleReferenceError) as err:
        # A generated movement can be violent enough for the contact solver to fail (e.g. SAP's "factorization
        # not ready"), or be refused at the door (past a joint limit): that movement did not catch; keep the
        # reason instead of losing the whole study.
        return {**_FAILED_EPISODE, "error": str(err).splitlines()[0][:200]}
    from balero.library import to_jsonable

    return {"error": None, **to_jsonable({name: getattr(result, name, None) for name in _RESULT_FIELDS})}


_FAILED_EPISODE = {"duration": 0.0, "caught": False, "catch_time": float("nan"), "min_ball_cup_distance": float("nan"),
                   "max_tracking_error": float("nan"), "max_torque": [float("nan")] * 7,
                   "correction_active_time": 0.0, "correction_peak_torque": 0.0, "realtime_factor": float("nan")}

_MESHCAT = None


def _worker_meshcat():
    global _MESHCAT  # one Meshcat server per worker process, reused for every replay it records
    if _MESHCAT is None:
        from pydrake.geometry import Meshcat

        _MESHCAT = Meshcat()
    _MESHCAT.Delete()
    return _MESHCAT


def execute(tasks, jobs, *, progress=True, desc="executing"):
    """Run rollout tasks ``(times, x, correction, seed, record[, caption])`` (see ``_rollout``) in ``jobs``
    processes (or on the active joblib backend, :mod:`balero.parallel`); results in order."""
    return parallel_map(_rollout, tasks, jobs, progress=progress, desc=desc, unit="episode")


# ----------------------------------------------------------------------------------- catch conditioning
_WORKER_CACHE: dict = {}
"""Per process: loaded libraries by (directory, fingerprint), and samplers by (directory, fingerprint, template,
options). Workers outlive a call (loky and Dask keep theirs), so the key holds the library's fingerprint: a new
library saved at the same path is loaded again, never served stale."""


def _library_fingerprint(library_dir) -> str:
    """sha256 of the files of the library directory (names and bytes): what the workers' cache is keyed by."""
    import hashlib

    digest = hashlib.sha256()
    for path in sorted(Path(library_dir).iterdir()):
        if path.is_file():
            digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


SEARCHES_TOGETHER = 5
"""Catch-conditioned searches of one template run side by side in one worker task
(``CatchConditionedSampler.sample_many``): they share the forward model's runs, whose cost per step grows far
slower than the number of paths (``benchmarks/bench_forward_model.py``), and the results are those of searching
one at a time."""


def _condition_task(task):
    """Worker: catch-conditioned movements of template k of the library saved at ``library_dir``, one per seed."""
    from balero.conditioning import CatchConditionedSampler
    from balero.library import TemplateLibrary

    library_dir, fingerprint, k, seeds, options = task
    key = (library_dir, fingerprint, k, repr(sorted(options.items())))  # repr: option values may be lists
    if key not in _WORKER_CACHE:
        if (library_dir, fingerprint) not in _WORKER_CACHE:
            stale = [old for old in _WORKER_CACHE if old[0] == library_dir]  # an older library at this path
            for old in stale:
                del _WORKER_CACHE[old]
            # once per worker, not per template
            _WORKER_CACHE[(library_dir, fingerprint)] = TemplateLibrary.load(library_dir)
        library = _WORKER_CACHE[(library_dir, fingerprint)]
        _WORKER_CACHE[key] = CatchConditionedSampler(library.model, k, sample_rate=library.sample_rate,
                                                     config=_conditioning_config(options))
    t0 = time.perf_counter()
    found = _WORKER_CACHE[key].sample_many([np.random.default_rng(s) for s in seeds])
    seconds = (time.perf_counter() - t0) / len(seeds)  # searched together: the time is shared evenly
    names = ("predicted_catch", "predicted_entry_time", "predicted_miss_distance", "z_norm", "z0_norm", "attempts",
             "rollouts", "noise_scale")
    return [(m.movement, {**{name: getattr(m, name) for name in names}, "seconds": seconds}) for m in found]


def _conditioning_config(options):
    from balero.conditioning import ConditioningConfig

    try:
        return ConditioningConfig(**dict(options or {}))
    except TypeError as err:
        raise ValueError(f"bad conditioning options {options!r}: {err}") from None


def condition_movements(library_dir, n_templates, n, seed, *, options=None, jobs=1, progress=True):
    """``n`` catch-conditioned movements per template (``balero.conditioning``), searched in ``jobs`` processes
    (or on the active joblib backend, :mod:`balero.parallel`).

    Returns:
        (movements, infos): per template a list of ``n`` (T, 14) arrays and a list of ``n`` dicts (predicted
        catch, entry time, miss distance, |z|, attempts, rollouts, seconds: the wall time of the searches run
        together, :data:`SEARCHES_TOGETHER` at a time, shared evenly among them).
    """
    fingerprint = _library_fingerprint(library_dir)
    seeds = np.random.SeedSequence([seed, 1]).spawn(n_templates)
    tasks = []
    for k in range(n_templates):
        template_seeds = [int(s) for s in seeds[k].generate_state(n)]
        tasks += [(str(library_dir), fingerprint, k, template_seeds[i:i + SEARCHES_TOGETHER], dict(options or {}))
                  for i in range(0, n, SEARCHES_TOGETHER)]
    results = parallel_map(_condition_task, tasks, jobs, progress=progress, desc="conditioning on a catch",
                           unit="batch")
    flat = [found for batch in results for found in batch]  # tasks are in template order, n movements each
    movements = [[flat[k * n + i][0] for i in range(n)] for k in range(n_templates)]
    infos = [[flat[k * n + i][1] for i in range(n)] for k in range(n_templates)]
    return movements, infos


def _tracking_reason(track, caught, *, needs_catches=False):
    """[the tracking reason] when failed rollouts track clearly worse than caught ones (or than 0.05 rad when
    none caught, unless ``needs_catches``), else []."""
    if not track.size or caught.all() or (needs_catches and not caught.any()):
        return []
    failed = np.nanmedian(track[~caught])
    if failed > max(0.05, 2 * np.nanmedian(track[caught]) if caught.any() else 0.05):
        return [f"tracking: failed rollouts track worse (median max error {failed:.3f} rad)"]
    return []


def diagnose(rollouts_with, mean_with, member_replays, catch_rate_with, spread=None, *, bar=0.8,
             conditioning=None):
    """One sentence on why a template falls short of ``bar`` (or that it does not); ``spread`` is the template's
    ``balero.evaluation.Spread`` (or None); ``conditioning`` the per-movement search infos when the rollouts are
    catch-conditioned (``condition_movements``)."""
    if catch_rate_with >= bar:
        return "meets the bar"
    track = np.array([r["max_tracking_error"] for r in rollouts_with], float)
    caught = np.array([bool(r["caught"]) for r in rollouts_with])
    reasons = []
    if conditioning is not None:
        predicted = np.array([i["predicted_catch"] for i in conditioning])
        if (~predicted).any():
            misses = np.array([i["predicted_miss_distance"] for i in conditioning if not i["predicted_catch"]], float)
            tilted = int(np.isnan(misses).sum())  # best found: the ball enters a tilted cup
            near = f"median best near miss {100 * np.median(misses[~np.isnan(misses)]):.1f} cm" \
                if tilted < misses.size else "no near miss measured"
            if tilted:
                near += f"; {tilted} into a cup tilted too far"
            reasons.append(f"the search found no movement predicted to catch for {(~predicted).sum()}/"
                           f"{predicted.size} draws ({near}): the template rarely reaches a catch near its typical "
                           f"initial states")
        lost = predicted & ~caught
        if lost.any():
            reasons.append(f"{lost.sum()} of {predicted.sum()} predicted catches missed in Drake: the forward "
                           f"model (point ball, rigid string, commanded cup path) and the world disagree there")
        reasons += _tracking_reason(track, caught, needs_catches=True)
        return "; ".join(reasons) or "no single cause found"
    failures = sum(r.get("error") is not None for r in rollouts_with)
    if failures:
        reasons.append(f"{failures}/{len(rollouts_with)} sampled movements were so violent that the contact solver "
                       "failed")
    if member_replays and not all(r["caught"] for r in member_replays):
        reasons.append(f"{sum(not r['caught'] for r in member_replays)}/{len(member_replays)} replayed member "
                       "recordings miss too, so the recorded joint angles themselves are not precise enough "
                       "to catch open loop")
    reasons += _tracking_reason(track, caught)
    if mean_with is not None and mean_with["caught"]:
        reasons.append("sampling noise: the noise-free mean movement catches, sampled ones scatter too much")
    elif mean_with is not None:
        detail = ""
        if spread is not None and np.isfinite(spread.mean_to_member_average):
            gap = spread.mean_to_member_average
            detail = (f"; it is the members' average to {gap:.3f} rad, so averaging the members' joint angles is "
                      f"what misses" if gap < 0.03 else f"; it departs from the members' average by {gap:.3f} rad")
        reasons.append(f"the template itself: even its noise-free mean movement misses (closest ball-cup "
                       f"distance {100 * mean_with['min_ball_cup_distance']:.1f} cm){detail}")
    if spread is not None and np.isfinite(spread.members) and spread.members > 0:
        ratio = spread.samples / spread.members
        if ratio > 1.5:
            reasons.append(f"the model's noise is too large: sampled movements spread {spread.samples:.2f} rad about "
                           f"the mean, {ratio:.1f}x the members' {spread.members:.2f} rad")
        else:
            reasons.append(f"sampled movements vary about as much as the members ({spread.samples:.2f} vs "
                           f"{spread.members:.2f} rad RMS) but not in the members' coordinated way (each member's "
                           f"catch fits its own swing)")
    return "; ".join(reasons) or "no single cause found"


# ------------------------------------------------------------------------------------------------- study
def run_study(config: StudyConfig, dataset=None) -> dict:
    """Run the whole study; writes everything under ``config.out`` and returns the report dict.

    Args:
        config: the settings.
        dataset: the demonstrations, any object with ``sequences``, ``labels``, ``style_names``, ``sample_rate``
            and ``cup_paths`` (as ``balero.demos.load`` returns), or plain ``balero.recordings.Recordings`` with
            the arm's 14 columns; default: loaded from ``config.data`` (with ``config.recordings``). Labels may be
            None: the report then has no agreement figures (``ari``, ``nmi``, ``purity``, ``confusion`` None).
    """
    from balero import plots
    from balero.evaluation import clustering_agreement, recognition_rate, resemblance, spread

    if config.catch_conditioning:
        _conditioning_config(config.conditioning)  # bad options fail now, not after the learning
    from balero.paths import OUTPUT_MARKER, check_output_folder

    out = check_output_folder(config.out)  # never write into a folder of someone else's files
    out.mkdir(parents=True, exist_ok=True)
    (out / OUTPUT_MARKER).write_text("written by balero run; balero may replace what is in this folder\n")
    timings = {}
    t_start = t0 = time.perf_counter()
    log = _Log(config.progress)

    if dataset is None:
        dataset = load_dataset(config.data, **config.recordings)
    dataset = study_data(dataset)
    has_labels = dataset.labels is not None
    timings["load"] = time.perf_counter() - t0
    log(f"loaded {len(dataset.sequences)} demonstrations ("
        + (f"{len(dataset.style_names)} presenter styles" if has_labels else "no labels: no agreement scores")
        + f", {dataset.sample_rate:g} Hz)")

    t0 = time.perf_counter()
    if config.library is not None:
        from balero.library import TemplateLibrary

        library = TemplateLibrary.load(config.library)
        library.members = [np.flatnonzero(library.model.predict(dataset.sequences) == k).tolist()
                           for k in range(library.n_templates)]
    else:
        library = learn_library(dataset, config, verbose=1 if config.progress else 0)
    library.save(out / "library")
    timings["learn"] = time.perf_counter() - t0
    n_templates = library.n_templates
    log(f"learned {n_templates} templates in {timings['learn']:.0f} s")

    demo_templates = library.model.predict(dataset.sequences)
    agreement = clustering_agreement(np.asarray(dataset.labels), demo_templates) if has_labels else None
    if agreement is not None:
        log(f"agreement with the presenter's styles: ARI {agreement.ari:.3f}, NMI {agreement.nmi:.3f}")

    t0 = time.perf_counter()
    rng_seeds = np.random.SeedSequence(config.seed).spawn(n_templates)
    generated, means = [], []
    for k in range(n_templates):
        g, m = generate_movements(library, k, config.n_rollouts, int(rng_seeds[k].generate_state(1)[0]))
        generated.append(g)
        means.append(m)
    conditioning = None
    if config.catch_conditioning:
        conditioned, conditioning = condition_movements(out / "library", n_templates, config.n_rollouts,
                                                        config.seed, options=config.conditioning,
                                                        jobs=config.jobs, progress=config.progress)
    # The executed movements: the catch-conditioned ones when conditioning, else the paper's plain samples.
    executed = conditioned if config.catch_conditioning else generated
    scale = np.std(np.concatenate(dataset.sequences), axis=0)
    recognition, resemblances, recognition_plain = [], [], []
    for k in range(n_templates):
        recognition.append(recognition_rate(library.model, np.stack(executed[k]), k))
        recognition_plain.append(recognition_rate(library.model, np.stack(generated[k]), k)
                                 if config.catch_conditioning else recognition[-1])
        resemblances.append(resemblance(executed[k], dataset.sequences, demo_templates, k, scale=scale))
    spreads = [spread(generated[k], means[k], [dataset.sequences[n] for n in library.members[k]])
               if library.members[k] else None for k in range(n_templates)]
    timings["generate"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    dt = 1.0 / library.sample_rate

    def times_of(x):
        return config.lead_in + np.arange(len(x)) * dt

    tasks, index = [], []
    for k in range(n_templates):
        for i, x in enumerate(executed[k]):
            for corr in (True, False):
                tasks.append((times_of(x), x, corr, i, None))
                index.append((k, "sample", corr))
        if config.catch_conditioning:
            for i, x in enumerate(generated[k]):
                for corr in (True, False):
                    tasks.append((times_of(x), x, corr, i, None))
                    index.append((k, "paper", corr))
        for corr in (True, False):
            tasks.append((times_of(means[k]), means[k], corr, 0, None))
            index.append((k, "mean", corr))
        # Member recordings replayed as references, with the correction as for the generated movements: if
        # these miss, the recordings themselves are not precise enough to catch open loop (a diagnosis).
        for n in library.members[k][: config.n_member_replays]:
            x = dataset.sequences[n]
            tasks.append((times_of(x), x, True, 0, None))
            index.append((k, "member", True))
    results = execute(tasks, config.jobs, progress=config.progress)
    timings["execute"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    replay_files = []
    if config.replays:
        # One executed movement per template (the first catch-conditioned one, or the noise-free mean).
        shown = [executed[k][0] if config.catch_conditioning else means[k] for k in range(n_templates)]
        generation = "catch-conditioned sample" if config.catch_conditioning else "noise-free mean"
        replay_tasks = [(times_of(shown[k]), shown[k], True, 0, str(out / "replays" / f"template_{k}.html"),
                         {"template": k, "generation": generation}) for k in range(n_templates)]
        (out / "replays").mkdir(exist_ok=True)
        execute(replay_tasks, config.jobs, progress=config.progress, desc="meshcat replays")
        replay_files = [t[4] for t in replay_tasks]
    timings["replays"] = time.perf_counter() - t0

    templates = []
    for k in range(n_templates):
        def pick(kind, corr=None):
            return [r for (kk, kd, c), r in zip(index, results) if kk == k and kd == kind and (corr is None or c == corr)]

        with_c, without_c = pick("sample", True), pick("sample", False)
        mean_with, mean_without = pick("mean", True)[0], pick("mean", False)[0]
        members = pick("member")
        rate_with, rate_without = _rate(with_c), _rate(without_c)
        paper_with, paper_without = (pick("paper", True), pick("paper", False)) if config.catch_conditioning \
            else (with_c, without_c)
        style = int(agreement.style_of_template[k]) if agreement and k < agreement.style_of_template.size else -1
        templates.append({
            "template": k,
            "members": len(library.members[k]),
            "member_indices": library.members[k],
            "weight": float(library.model.weights_[k]),
            "majority_style": dataset.style_names[style] if style >= 0 else None,
            "recognition_rate": recognition[k],
            "dtw_to_own_members_mean": float(np.mean(resemblances[k].to_own)),
            "dtw_to_other_templates_mean": float(np.mean(resemblances[k].to_other)),
            "dtw_nearest_is_own": resemblances[k].nearest_is_own,
            "n_rollouts": len(with_c),
            "catch_rate_with_correction": rate_with,
            "catch_rate_without_correction": rate_without,
            # how far the misses are (ball centre to the cup's inner bottom centre)
            "closest_ball_cup_distance_median_m": _closest(with_c),
            "correction_active_time_mean": float(np.mean([r["correction_active_time"] for r in with_c])),
            "correction_peak_torque_max": float(np.max([np.max(r["correction_peak_torque"]) for r in with_c])),
            "max_tracking_error_median": float(np.nanmedian([r["max_tracking_error"] for r in with_c]))
            if any(np.isfinite(r["max_tracking_error"]) for r in with_c) else float("nan"),
            "mean_movement_caught_with_correction": bool(mean_with["caught"]),
            "mean_movement_caught_without_correction": bool(mean_without["caught"]),
            "member_replays_caught": [bool(r["caught"]) for r in members],
            "simulation_failures": sum(r.get("error") is not None for r in with_c + without_c),
            "sample_spread_rad": spreads[k].samples if spreads[k] else float("nan"),
            "member_spread_rad": spreads[k].members if spreads[k] else float("nan"),
            "mean_to_member_average_rad": spreads[k].mean_to_member_average if spreads[k] else float("nan"),
            "generation": "catch-conditioned" if config.catch_conditioning else "paper",
            "paper_sampling": {
                "n_rollouts": len(paper_with),
                "catch_rate_with_correction": _rate(paper_with),
                "catch_rate_without_correction": _rate(paper_without),
                "recognition_rate": recognition_plain[k],
                "closest_ball_cup_distance_median_m": _closest(paper_with),
            },
            "conditioning": _conditioning_summary(conditioning[k], with_c) if conditioning else None,
            "diagnosis": diagnose(with_c, mean_with, members, rate_with, spreads[k],
                                  conditioning=conditioning[k] if conditioning else None),
            "replay": os.path.relpath(replay_files[k], out) if replay_files else None,
        })

    figures = _figures(out, dataset, library, demo_templates, executed, templates, agreement, plots,
                       generated_label="catch-conditioned" if config.catch_conditioning else "generated")
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start

    rates_with = [t["catch_rate_with_correction"] for t in templates]
    rates_without = [t["catch_rate_without_correction"] for t in templates]
    report = {
        "format": REPORT_FORMAT,
        "version": REPORT_VERSION,
        "config": _plain_config(config),
        "data": {"source": str(config.data or "shipped default"), "n_sequences": len(dataset.sequences),
                 "style_names": list(dataset.style_names), "sample_rate": float(dataset.sample_rate)},
        "n_templates": n_templates,
        "n_styles": agreement.n_styles if agreement else None,
        "ari": agreement.ari if agreement else None,
        "nmi": agreement.nmi if agreement else None,
        "purity": agreement.purity if agreement else None,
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
        "recognition_rate_mean": float(np.mean(recognition)),
        "figures": {k: os.path.relpath(v, out) for k, v in figures.items()},
        "timings": timings,
    }
    report["bars"] = _bars(report)
    _write_text(out / "report.json", json.dumps(report, indent=2))
    _write_text(out / "summary.md", summary_markdown(report, agreement.table(dataset.style_names) if agreement
                                                      else None))
    log(f"catch rate with correction {report['catch_rate_with_correction_mean']:.2f}, without "
        f"{report['catch_rate_without_correction_mean']:.2f}; report in {out}")
    return report


def _rate(results):
    return float(np.mean([bool(r["caught"]) for r in results])) if results else float("nan")


def _closest(results):
    d = np.array([r["min_ball_cup_distance"] for r in results], float)
    return float(np.nanmedian(d)) if np.isfinite(d).any() else float("nan")


def _conditioning_summary(infos, rollouts_with):
    """How the catch-conditioned movements of one template were found, and how the prediction held in Drake."""
    predicted = np.array([i["predicted_catch"] for i in infos])
    caught = np.array([bool(r["caught"]) for r in rollouts_with])
    return {
        "predicted_catch_rate": float(predicted.mean()),
        "caught_when_predicted": float(caught[predicted].mean()) if predicted.any() else float("nan"),
        "z_norm_median": float(np.median([i["z_norm"] for i in infos])),
        "z0_norm_median": float(np.median([i["z0_norm"] for i in infos])),
        "forward_rollouts_median": float(np.median([i["rollouts"] for i in infos])),
        "reduced_noise_share": float(np.mean([i["noise_scale"] < 1.0 for i in infos])),
        "seconds_median": float(np.median([i["seconds"] for i in infos])),
    }


def _bars(report):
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


def _figures(out, dataset, library, demo_templates, generated, templates, agreement, plots,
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
    if agreement is not None:
        files["confusion"] = plots.plot_confusion(agreement.confusion, fig_dir / "confusion.png",
                                                  style_names=list(dataset.style_names))
    return files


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
        f"**{report['n_templates']} templates** found (best lower bound {report['lower_bound']:.1f})"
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
        "## Bars",
        "",
        *[f"- {name}: {'PASS' if ok else 'FAIL'}" for name, ok in report["bars"].items()],
        "",
        *_restarts_table(report.get("restarts") or []),
        "## Where the time went",
        "",
        *[f"- {stage}: {seconds:.1f} s" for stage, seconds in report["timings"].items()],
        "",
    ]
    return "\n".join(lines)


def _restarts_table(restarts) -> list[str]:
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


def _plain_config(config):
    d = asdict(config)
    d["n_components"] = list(d["n_components"])
    return d


def _write_text(path, text):
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)


class _Log:
    def __init__(self, enabled):
        self.enabled = enabled

    def __call__(self, msg):
        if self.enabled:
            tqdm.write(f"[balero] {msg}")
