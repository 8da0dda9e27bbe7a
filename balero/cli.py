"""The ``balero`` command line (also ``python -m balero``).

Sub-commands:
    run       the whole study on the shipped demonstrations (or --data): learn, score, execute, report
    learn     learn a template library from a dataset file
    execute   execute one template of a library on the simulated arm (optionally in Meshcat / to HTML)
    show      summarise a saved library
    recognize the posterior over a library's templates while a recording unfolds (10 %, 20 %, ... of it)
    demos     generate demonstrations with the simulated presenter (see ``balero demos --help``)

Heavy modules (Drake, the learner) are imported inside the commands, so ``--help`` answers at once.

Errors. A user error (bad input, a file that is missing, corrupt or cannot be written: ``ValueError``,
``OSError``) prints one line, ``balero: error: ...``, and exits with 2; anything else is an internal error: one
line that says so, exit status 1. ``--debug`` shows the traceback of either. Output paths are checked before any
long work (``balero.paths``). Messages and warnings name the learner's settings by the flags that set them
(``--seed``, not ``random_state``); a warning is one line, ``balero: warning: ...``. A reader that closes the
output early (``balero show LIB | head``) ends the command quietly, exit status 0.

Progress bars are drawn only when stderr is a terminal, unless ``--progress`` / ``--no-progress`` says otherwise.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import warnings
from pathlib import Path

from balero.parallel import add_scheduler_argument, scheduler


def _positive_int(text):
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_int(text):
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _add_recording_options(parser) -> None:
    """Options for plain recording files (balero.recordings; docs/formats.md)."""
    group = parser.add_argument_group("plain recordings (a folder of CSV files, a long-form CSV/Parquet file, "
                                      "an .npz of arrays; see docs/formats.md)")
    group.add_argument("--columns", nargs="+", metavar="NAME",
                       help="data columns to use, in this order (space- or comma-separated); default all but "
                            "time, label and trial")
    group.add_argument("--sample-rate", type=_positive_float, metavar="HZ",
                       help="rate of files without a time column (default 200); with one, the rate to resample to "
                            "(default 1 / median time step)")
    group.add_argument("--estimate-velocities", action="store_true",
                       help="append Savitzky-Golay velocities of every column (55 ms window, as the presenter's "
                            "recording)")
    group.add_argument("--interleaved-trials", action="store_true",
                       help="long form: the rows of different trials may be interleaved (by default each trial's "
                            "rows must be contiguous, so that two sessions reusing trial names are refused)")


def _recording_options(args) -> dict:
    columns = None if args.columns is None else [c for part in args.columns for c in part.split(",") if c]
    return {"columns": columns, "sample_rate": args.sample_rate, "estimate_velocities": args.estimate_velocities,
            "interleaved_trials": args.interleaved_trials}


def _add_progress_option(parser) -> None:
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                        help="draw progress bars, and print run's stage messages (default: only when stderr is a "
                             "terminal)")


def _progress(args) -> bool:
    """Progress bars: as ``--progress`` / ``--no-progress`` says, else only on a terminal (never carriage returns
    in a redirected log)."""
    if args.progress is not None:
        return args.progress
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stderr
        return False


def _loaded(dataset, data) -> str:
    """The one line ``balero learn`` prints about what it read, before it learns."""
    from balero.recordings import summary_line

    columns = getattr(dataset, "columns", None)
    if columns is None:  # balero's dataset file: the arm's 14 columns
        from balero.arm import OBS_NAMES

        columns = OBS_NAMES
    labels = getattr(dataset, "labels", None)
    n_labels = None if labels is None else len(getattr(dataset, "label_names", None)
                                               or getattr(dataset, "style_names", None) or set(labels.tolist()))
    line = summary_line(dataset.sequences, dataset.sample_rate, columns, n_labels,
                        getattr(dataset, "resampled", ()))
    return f"loaded {data or 'the shipped demonstrations'}: {line}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="balero",
        description="Motion template libraries from demonstrations (Chiappa, Kober & Peters, NIPS 2008), "
                    "executed on a simulated 7-DoF arm playing ball-in-a-cup in Drake.",
    )
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="the whole study: learn, score, execute, report",
                         description="Learn the template library from the demonstrations, report how it agrees "
                                     "with the presenter's styles, execute generated movements of every template "
                                     "with and without the Jacobian-transpose correction, and write a report.")
    run.add_argument("--data", help="dataset file (balero.demos format) or plain recordings with the arm's 14 "
                                    "columns (docs/formats.md); default: the shipped 124 demonstrations")
    run.add_argument("--out", default="balero-out", help="output directory (default: %(default)s)")
    run.add_argument("--quick", action="store_true", help="a first look in a few minutes (one restart, "
                                                          "fewer iterations and rollouts)")
    run.add_argument("--jobs", type=_positive_int, default=2, help="worker processes (default: %(default)s)")
    run.add_argument("--seed", type=_non_negative_int, default=0, help="master seed (default: %(default)s)")
    run.add_argument("--rollouts", type=_positive_int, help="generated movements per template")
    run.add_argument("--no-replays", action="store_true", help="skip the Meshcat HTML replays")
    _learner_argument(run)
    run.add_argument("--library", help="execute and score this learned library instead of learning one")
    run.add_argument("--paper-sampling", action="store_true",
                     help="execute only movements sampled the paper's way, not conditioned on a predicted catch "
                          "(see balero.conditioning)")
    add_scheduler_argument(run)
    _add_recording_options(run)
    run.set_defaults(func=_cmd_run)

    learn = sub.add_parser("learn", help="learn a template library from a dataset",
                           description="Fit the VB Dirichlet mixture of Bayesian LGSSMs to a dataset's sequences "
                                       "and save the library.")
    learn.add_argument("data", help="dataset file (balero.demos format), plain recordings (a folder of CSV files, a "
                                    "long-form CSV/Parquet file, an .npz of arrays), or 'default' for the shipped "
                                    "dataset")
    learn.add_argument("--out", required=True, help="library directory to write")
    learn.add_argument("--hidden-dim", type=_positive_int, default=35, help="H (default: %(default)s)")
    learn.add_argument("--components", type=_positive_int, nargs="+", default=[20, 30, 40, 50],
                       help="initial component counts to restart from (default: 20 30 40 50)")
    learn.add_argument("--n-init", type=_positive_int, default=1, help="restarts per component count")
    learn.add_argument("--max-iter", type=_positive_int, default=300,
                       help="VB iterations choosing the templates (default: %(default)s); --mu-refine-iter more "
                            "follow")
    learn.add_argument("--jobs", type=_positive_int, default=2, help="parallel restarts (default: %(default)s)")
    learn.add_argument("--seed", type=_non_negative_int, default=0, help="seed (default: %(default)s)")
    _learner_argument(learn)
    learn.add_argument("--merge-moves", type=_non_negative_int, default=0,
                       help="merge candidates tried per round at the end of template selection; a merge is kept "
                            "only if it raises the bound (default: %(default)s, off)")
    learn.add_argument("--init-from-labels", action="store_true",
                       help="start every restart from the dataset's labels instead of k-means and random starts; "
                            "the bound decides from there (see benchmarks/bound_vs_labels.py)")
    add_scheduler_argument(learn)
    _add_recording_options(learn)
    learn.set_defaults(func=_cmd_learn)

    ex = sub.add_parser("execute", help="execute one template on the simulated arm",
                        description="Sample a movement from a template (or its noise-free mean) and execute it "
                                    "through template source -> inverse dynamics -> arm in Drake.")
    ex.add_argument("library", help="library directory (from `balero learn` or `balero run`)")
    ex.add_argument("--template", type=int, required=True, help="template index")
    ex.add_argument("--seed", type=_non_negative_int, default=0,
                    help="seed of the sampled movement (default: %(default)s)")
    kind = ex.add_mutually_exclusive_group()
    kind.add_argument("--mean", action="store_true", help="execute the noise-free mean movement")
    kind.add_argument("--catch-conditioned", action="store_true",
                      help="search the template's movements for one the ball's forward model predicts to catch "
                           "(balero.conditioning) and execute that")
    ex.add_argument("--no-correction", action="store_true", help="switch the Jacobian-transpose correction off")
    ex.add_argument("--replan", action="store_true",
                    help="re-plan the movement's catch from the ball it sees while it moves (balero.replanning): "
                         "the catch-conditioned movement with --catch-conditioned, the noise-free mean with --mean, "
                         "else one drawn the paper's way (h_1 and the state noise)")
    ex.add_argument("--noisy-sensor", action="store_true",
                    help="with --replan: see the ball 4 mm and 0.05 m/s off, 25 ms late, at 100 Hz")
    ex.add_argument("--arm-mass-scale", type=_positive_float, default=1.0, metavar="S",
                    help="the controller's model of the arm has its link masses times S (default: %(default)s)")
    ex.add_argument("--meshcat", action="store_true", help="visualise live in Meshcat (prints the URL)")
    ex.add_argument("--record", metavar="FILE.html", help="save a standalone Meshcat HTML replay")
    ex.set_defaults(func=_cmd_execute)

    show = sub.add_parser("show", help="summarise a saved library")
    show.add_argument("library", help="library directory")
    show.add_argument("--tree", action="store_true",
                      help="also print the merge tree over the components and where it is cut (docs/math.md §16)")
    show.set_defaults(func=_cmd_show)

    recut = sub.add_parser("recut", help="cut a saved library's merge tree at another number of templates",
                           description="Writes a new library whose templates are the saved model's components "
                                       "grouped anew, without refitting (docs/math.md §16).")
    recut.add_argument("library", help="library directory")
    recut.add_argument("--templates", type=_positive_int, default=None, metavar="K",
                       help="the number of templates (default: the automatic cut)")
    recut.add_argument("--out", required=True, help="library directory to write")
    recut.set_defaults(func=_cmd_recut)

    rec = sub.add_parser("recognize", help="which template a recording belongs to, while it unfolds",
                         description="Stream a recording through the library's recogniser (docs/math.md §18, §17) and "
                                     "print the posterior over templates after every --every per cent of it.")
    rec.add_argument("library", help="library directory")
    rec.add_argument("recording", help="a recording file or folder (docs/formats.md); read at the library's rate, "
                                       "its columns named as the library's")
    rec.add_argument("--trial", type=_non_negative_int, default=0,
                     help="which trial of a file holding several (default: %(default)s)")
    rec.add_argument("--every", type=_positive_int, default=10, metavar="PERCENT",
                     help="print after every this many per cent of the frames (default: %(default)s)")
    rec.add_argument("--top", type=_positive_int, default=3, help="templates printed per line (default: %(default)s)")
    rec.add_argument("--law", choices=("shape", "lgssm"), default=None,
                     help="recognise under the templates' shape laws (docs/math.md §18; the default where the library "
                          "has them) or their LGSSMs (docs/math.md §17; the default for a library saved without "
                          "shape data)")
    rec.set_defaults(func=_cmd_recognize)

    demos = sub.add_parser("demos", help="generate demonstrations with the simulated presenter",
                           description="The simulated presenter: nine Balero styles performed with human "
                                       "variability, recorded at 200 Hz like a motion-capture pipeline.")
    try:
        from balero.demos import cli as demos_cli
    except ImportError:  # the presenter is optional for the other commands
        demos_cli = None
    if demos_cli is not None:
        demos_cli.add_arguments(demos)
        demos.set_defaults(func=demos_cli.run)
    else:
        demos.set_defaults(func=lambda args: _fail("the presenter (balero.demos) is not available"))
    for command in (run, learn, ex, show, recut, rec, demos):  # --debug also after the sub-command; SUPPRESS keeps the top one
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                             help="show the traceback of an error")
    for command in (run, learn):
        _add_progress_option(command)
    return parser


LEARNER_NAMES = ("time", "paper", "phase")  # balero.learn.LEARNERS' keys, without importing the learner for --help


def _learner_argument(parser) -> None:
    parser.add_argument("--learner", choices=LEARNER_NAMES, default="time",
                        help="time: time-indexed templates (the default); paper: the paper's model (free mu_t); "
                             "phase: phase-indexed templates with duration laws (docs/math.md §15)")
    parser.add_argument("--likelihood-power", type=_power, default=None, metavar="B",
                        help="temper every sequence's likelihood to the power B in (0, 1] (default: the "
                             "learner's, 1): lower merges templates (docs/math.md §15.3, bound-analysis.md §11)")
    parser.add_argument("--templates", type=_templates, default=None, metavar="K|LO:HI",
                        help="the number of templates: K exactly, or LO:HI for the automatic cut kept in that range "
                             "(default: the automatic cut of the merge tree over the components, docs/math.md §16)")
    parser.add_argument("--template-rule", choices=("tree", "components"), default=None,
                        help="tree: templates are groups of the bound's components (the default); components: every "
                             "component the bound keeps is a template (balero before templates, and --learner paper)")
    parser.add_argument("--mu-refine-iter", type=_non_negative_int, default=None, metavar="N",
                        help="time learner: VB iterations with mu_t free after the --max-iter ones that choose the "
                             "templates (default: 50; run --quick: 20; 0: none)")
    parser.add_argument("--hold-assignments", type=_non_negative_int, default=None, metavar="N",
                        help="VB iterations, from a k-means start, in which the assignments stay put and every "
                             "starting component fits its own cluster (default: 30; 0: none; docs/math.md §9.5)")


def _power(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1], got {text}") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1], got {text}")
    return value


def _templates(text):
    """``--templates``: K, or LO:HI."""
    parts = text.split(":")
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or min(values, default=0) < 1 or (len(values) == 2 and values[0] > values[1]):
        raise argparse.ArgumentTypeError(f"must be a number of templates K >= 1 or a range LO:HI with 1 <= LO <= HI, "
                                         f"got {text}")
    return values[0] if len(values) == 1 else tuple(values)


def _with_learner_options(config, args):
    """``config`` with ``--likelihood-power``, ``--mu-refine-iter``, ``--hold-assignments``, ``--templates`` and
    ``--template-rule`` added to its learner options."""
    from dataclasses import replace

    options = {name: value for name, value in (("likelihood_power", args.likelihood_power),
                                               ("mu_refine_iter", args.mu_refine_iter),
                                               ("hold_assignments", args.hold_assignments),
                                               ("n_templates", args.templates),
                                               ("template_rule", args.template_rule)) if value is not None}
    if args.templates is not None and args.template_rule == "components":
        raise ValueError("--templates needs --template-rule tree (with 'components' every component is a template)")
    if args.templates is not None and args.learner == "paper" and args.template_rule is None:
        options["template_rule"] = "tree"  # a number of templates asks for the tree
    return replace(config, learner_options={**config.learner_options, **options}) if options else config


def _fail(message) -> int:
    print(f"balero: error: {message}", file=sys.stderr)
    return 2


def _cmd_run(args) -> int:
    from balero.study import StudyConfig, check_output_folder, load_dataset, run_study

    check_output_folder(args.out)  # before the learning: never write into someone else's folder

    overrides = {"data": args.data, "out": args.out, "jobs": args.jobs, "seed": args.seed,
                 "replays": not args.no_replays, "library": args.library,
                 "catch_conditioning": not args.paper_sampling, "recordings": _recording_options(args),
                 "learner": args.learner}
    if args.rollouts:
        overrides["n_rollouts"] = args.rollouts
    overrides["progress"] = _progress(args)
    config = _with_learner_options(StudyConfig.quick(**overrides) if args.quick else StudyConfig(**overrides), args)
    if args.data is not None and not Path(args.data).exists():
        return _fail(f"no dataset at {args.data}")
    dataset = load_dataset(args.data, **config.recordings)
    print(_loaded(dataset, args.data), flush=True)
    report = run_study(config, dataset=dataset)
    agreement = f"ARI {report['ari']:.3f}, NMI {report['nmi']:.3f}" if report["ari"] is not None else "no labels"
    print(f"{report['n_templates']} templates, {agreement}, catch rate "
          f"{report['catch_rate_with_correction_mean']:.2f} with / {report['catch_rate_without_correction_mean']:.2f}"
          f" without correction; {Path(args.out) / 'summary.md'}")
    return 0


def _cmd_learn(args) -> int:
    from balero.library import check_save_target
    from balero.study import StudyConfig, learn_library, load_dataset

    check_save_target(args.out)  # before the fit: a path we may not replace, or cannot write, loses no compute

    data = None if args.data == "default" else args.data
    if data is not None and not Path(data).exists():
        return _fail(f"no dataset at {data}")
    dataset = load_dataset(data, **_recording_options(args))
    print(_loaded(dataset, data), flush=True)
    options = {"merge_moves": args.merge_moves}
    if args.init_from_labels:
        if getattr(dataset, "labels", None) is None:
            return _fail(f"--init-from-labels: {data} has no labels (a 'label' column)")
        options["init_params"] = dataset.labels
    config = StudyConfig(data=data, hidden_dim=args.hidden_dim, n_components=tuple(args.components),
                         n_init=args.n_init, max_iter=args.max_iter, seed=args.seed, jobs=args.jobs,
                         learner=args.learner, learner_options=options)
    library = learn_library(dataset, _with_learner_options(config, args), verbose=int(_progress(args)))
    library.save(args.out)
    print(library.describe())
    print(f"saved to {args.out}")
    return 0


def _cmd_execute(args) -> int:
    import numpy as np

    from balero.library import TemplateLibrary
    from balero.sim import simulate_episode

    library = TemplateLibrary.load(args.library)
    library.template(args.template)  # validates the index with a clear message
    from balero.recordings import missing_arm_columns

    problem = missing_arm_columns(library.obs_names)
    if problem:
        return _fail(f"{args.library} cannot be executed on the arm: {problem}")
    if args.record:
        from balero.paths import check_writable_folder

        check_writable_folder(Path(args.record).absolute().parent)
        from balero.sim.meshcat_tools import check_replay_target

        check_replay_target(args.record)  # before the episode: never over someone else's file
    if args.noisy_sensor and not args.replan:
        return _fail("--noisy-sensor is how the re-planner sees the ball: give --replan too")
    if args.replan:
        return _execute_replanned(args, library)
    if args.catch_conditioned:
        from balero.conditioning import sample_catching

        (found,) = sample_catching(library.model, args.template, 1, random_state=args.seed,
                                   sample_rate=library.sample_rate)
        print(f"template {args.template}: {'a catch predicted' if found.predicted_catch else 'no catch predicted'} "
              f"after {found.rollouts} forward-model rollouts (|eps| = {found.eps_norm:.1f})")
        x = found.movement[None]
    else:
        x, _ = library.sample(1, template=args.template, random_state=np.random.default_rng(args.seed),
                              noise=not args.mean)
    times = 0.5 + np.arange(x.shape[1]) / library.sample_rate  # a 0.5 s hold first, as in balero.study
    meshcat = None
    if args.meshcat or args.record:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}")
    from balero.sim import BaleroConfig

    result = simulate_episode((times, x[0]), correction=not args.no_correction, meshcat=meshcat,
                              record=args.record, seed=args.seed,
                              config=BaleroConfig(control_mass_scale=args.arm_mass_scale))
    print(f"template {args.template}: {'CAUGHT' if result.caught else 'missed'}"
          + (f" at {result.catch_time:.2f} s" if result.caught else "")
          + f"; closest ball-cup distance {100 * result.min_ball_cup_distance:.1f} cm, "
            f"max tracking error {result.max_tracking_error:.3f} rad, correction active "
            f"{result.correction_active_time:.2f} s")
    if args.record:
        from balero.sim.meshcat_tools import replay_caption, set_caption

        how = "noise-free mean" if args.mean else "catch-conditioned sample" if args.catch_conditioned else \
            f"sampled (seed {args.seed})"
        from balero.sim.recognizer_system import recognition_caption, recognize_movement

        recognised = recognition_caption(recognize_movement(library.model, x[0], every=5), library.sample_rate,
                                         start_time=float(times[0]))
        set_caption(args.record, replay_caption(result, template=args.template,
                                                generation=how + (", correction off" if args.no_correction else ""),
                                                recognition=recognised))
        print(f"replay saved to {args.record}")
    return 0


def _execute_replanned(args, library) -> int:
    """``balero execute --replan``: the movement as a plan that a CatchReplanner re-plans from the ball it sees."""
    import numpy as np

    from balero.conditioning import TemplateCatchSampler
    from balero.sim import BaleroConfig
    from balero.sim.ball_sensor import BallSensorConfig
    from balero.sim.episode import EpisodeRunner
    from balero.sim.replanner import CatchReplanner, PlannedMovement, replan_config_for

    sampler = TemplateCatchSampler(library.model, args.template, sample_rate=library.sample_rate)
    if args.catch_conditioned:
        (found,) = sampler.sample_many([args.seed])
        component, base, eps = found.component, found.base, found.eps
        how = "catch-conditioned sample"
        print(f"template {args.template}: {'a catch predicted' if found.predicted_catch else 'no catch predicted'} "
              f"after {found.rollouts} forward-model rollouts (|eps| = {found.eps_norm:.1f})")
    elif args.mean:
        component = int(sampler.components[int(np.argmax(sampler.probabilities))])
        _, base, eps = sampler.sampler_of(component).noise_free_mean()
        how = "noise-free mean"
    else:
        ((component, _, base, eps),) = sampler.paper_draws([args.seed])
        how = f"drawn the paper's way (seed {args.seed})"
    sensor = (BallSensorConfig(position_noise=0.004, velocity_noise=0.05, latency=0.025, frame_rate=100.0)
              if args.noisy_sensor else BallSensorConfig.ideal())
    config = BaleroConfig(ball_sensor=sensor, control_mass_scale=args.arm_mass_scale)
    meshcat = None
    if args.meshcat or args.record:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}")
    replanner = CatchReplanner(sampler.sampler_of(component), replan_config_for(config))
    runner = EpisodeRunner(config, correction=not args.no_correction, meshcat=meshcat, replanner=replanner)
    if meshcat is not None:
        runner.simulator.set_target_realtime_rate(0.0 if args.record else 1.0)
    result = runner.run(PlannedMovement(base, eps, 0.5), seed=args.seed, record=args.record,
                        realtime_rate=0.0 if args.record or meshcat is None else 1.0)
    r = result.replan
    print(f"template {args.template}: {'CAUGHT' if result.caught else 'missed'}"
          + (f" at {result.catch_time:.2f} s" if result.caught else "")
          + f"; closest ball-cup distance {100 * result.min_ball_cup_distance:.1f} cm; re-planned {r['changes']} of "
            f"{r['updates']} updates, |eps| {r['eps_norm_initial']:.2f} -> {r['eps_norm_final']:.2f}, state noise "
            f"changed by {r['noise_change_norm']:.2f} (whitened), angles moved {r['angle_change_rms']:.3f} rad RMS, "
            f"slowest update {1e3 * r['update_seconds_max']:.0f} ms; "
            f"{'noisy' if args.noisy_sensor else 'ideal'} sensor, arm model masses x{args.arm_mass_scale:g}")
    if r.get("limit_repair"):
        print(f"the movement passed a joint limit and was first brought inside it ({r['limit_repair']['steps']} "
              f"steps: eps changed by {r['limit_repair']['eps_change_norm']:.2f}, the state noise by "
              f"{r['limit_repair']['noise_change_norm']:.2f})")
    if args.record:
        from balero.sim.meshcat_tools import replay_caption, set_caption

        set_caption(args.record, replay_caption(result, template=args.template, generation=how + ", re-planned"
                                                + (", correction off" if args.no_correction else "")))
        print(f"replay saved to {args.record}")
    return 0


def _cmd_show(args) -> int:
    from balero.library import TemplateLibrary

    print(TemplateLibrary.load(args.library).describe(tree=args.tree))
    return 0


def _cmd_recut(args) -> int:
    from balero.library import TemplateLibrary, check_save_target

    check_save_target(args.out)
    library = TemplateLibrary.load(args.library).recut(args.templates)
    library.save(args.out)
    print(library.describe(tree=True))
    print(f"saved to {args.out}")
    return 0


def _cmd_recognize(args) -> int:
    import numpy as np

    from balero.library import TemplateLibrary
    from balero.recordings import load_recordings

    library = TemplateLibrary.load(args.library)
    recordings = load_recordings(args.recording, columns=list(library.obs_names), sample_rate=library.sample_rate)
    if args.trial >= len(recordings):
        return _fail(f"--trial {args.trial}: {args.recording} holds {len(recordings)} trial(s)")
    x = recordings.sequences[args.trial]
    if args.law is None and getattr(library.model, "shape_data_", None) is None:
        print("this library has no shape data (saved by an earlier balero): recognising under its LGSSMs")
    recognizer = library.model.recognizer(law=args.law)
    n = len(x)
    stops = {max(1, int(round(n * p / 100))): p for p in range(args.every, 100, args.every)} | {n: 100}
    print(f"{recordings.trial_names[args.trial]}: {n} frames ({n / library.sample_rate:.2f} s) at "
          f"{library.sample_rate:g} Hz, {recognizer.n_templates} templates")
    for t in range(n):
        posterior = recognizer.update(x[t])
        if t + 1 in stops:
            best = np.argsort(-posterior)[: args.top]
            shown = "  ".join(f"T{k} {posterior[k]:.3f}" for k in best)
            print(f"{stops[t + 1]:>4d} % ({t + 1:>5d} frames, {(t + 1) / library.sample_rate:6.2f} s): {shown}")
    if recognizer.is_phase:
        final = recognizer.finish()
        print(f"ended ({n} frames known to be the whole movement): T{int(np.argmax(final))} {final.max():.3f}")
    return 0


def _user_message(err: BaseException) -> str:
    """One line for a user error; an OSError names its file; never advice to load a file with pickle."""
    if isinstance(err, OSError) and err.strerror:
        text = err.strerror + (f": {err.filename}" if err.filename else "")
    else:
        text = str(err) or type(err).__name__
    text = " ".join(text.split())
    return _without_pickle_advice(text) if "pickle" in text.lower() else text


def _without_pickle_advice(text: str) -> str:
    """``text`` less numpy's hint to load a damaged file "unsafely" with pickle (never balero's advice): each
    sentence that mentions pickle is dropped, or cut at its last ``": "`` before the mention."""
    kept = []
    for sentence in re.split(r"(?<=\.)\s+", text):
        at = sentence.lower().find("pickle")
        if at < 0:
            kept.append(sentence)
        elif ": " in sentence[:at]:
            kept.append(sentence[: sentence.rindex(": ", 0, at)])
    return " ".join(kept).rstrip(" :;,") or "a damaged file (not readable as numbers)"


# the learner's parameters as the flags of `balero learn` / `balero run` that set them
_FLAG_NAMES = {"random_state": "--seed", "n_components": "--components", "max_iter": "--max-iter",
               "hidden_dim": "--hidden-dim", "n_init": "--n-init", "mu_refine_iter": "--mu-refine-iter",
               "hold_assignments": "--hold-assignments", "likelihood_power": "--likelihood-power",
               "merge_moves": "--merge-moves", "n_jobs": "--jobs",
               "init_params": "--init-from-labels"}
_PARAMETER = re.compile(r"\b(" + "|".join(_FLAG_NAMES) + r")\b(=)?")


def _cli_names(text: str) -> str:
    """``text`` with the learner's parameter names replaced by the flags (``n_components=3`` -> ``--components 3``)."""
    return _PARAMETER.sub(lambda m: _FLAG_NAMES[m.group(1)] + (" " if m.group(2) else ""), text)


def _one_line_warnings(command):
    """A ``warnings.showwarning`` that prints ``balero: warning: ...`` in one line (no source line)."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        if command in ("learn", "run"):
            text = _cli_names(text)
        try:
            print(f"balero: warning: {text}", file=sys.stderr if file is None else file)
        except (OSError, ValueError):  # a closed stderr
            pass
    return show


def _quiet_stdout() -> None:
    """Point stdout at the null device, so that the interpreter's last flush does not fail again."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
        os.close(null)
    except (OSError, ValueError, AttributeError):  # stdout without a descriptor (captured)
        pass


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    with warnings.catch_warnings():
        if not debug:
            warnings.showwarning = _one_line_warnings(args.command)
        return _main(args, debug)


def _main(args, debug) -> int:
    """Runs the command; a user error, an internal error or a closed stdout is ended as the module docstring says."""
    try:
        # --scheduler (run, learn, demos): every parallel step of the command on that Dask cluster
        with scheduler(getattr(args, "scheduler", None)):
            status = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe is found here, not in the interpreter's last flush
        return status
    except KeyboardInterrupt:
        if debug:
            raise
        return _fail("interrupted")
    except BrokenPipeError:  # the reader closed the output early (`balero show LIB | head`): not an error
        _quiet_stdout()
        return 0
    except (ValueError, OSError) as err:  # bad input, or a file missing, corrupt or not writable
        if debug:
            raise
        text = _user_message(err)
        return _fail(_cli_names(text) if args.command in ("learn", "run") else text)
    except Exception as err:  # noqa: BLE001 (anything else is balero's fault: say so, in one line)
        if debug:
            raise
        print(f"balero: internal error: {type(err).__name__}: {_user_message(err)} (this is a bug in balero; run "
              "again with --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
