"""``balero demos``: generate demonstrations, search nominals, draw figures.

Examples::

    balero demos --n 124 --seed 0 --out demos.npz --jobs 2        # the default dataset (what is shipped)
    balero demos --n 18 --seed 1 --out small.npz --styles 0 3     # only C1 and C4
    balero demos --search-nominals --out nominals.json --jobs 2   # CMA-ES nominal search, checked in Drake
    balero demos --figures figs/                                  # figures of the shipped dataset
    balero demos --describe                                       # summary of the shipped dataset
    balero demos --n 124 --out demos.npz --scheduler tcp://host:8786   # the trials on a Dask cluster
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the ``balero demos`` options to `parser`."""
    parser.add_argument("--n", type=int, default=124, help="number of trials (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="master seed (default: %(default)s)")
    parser.add_argument("--out", help="dataset file to write (.npz); with --search-nominals, the nominals .json")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default: %(default)s)")
    from balero.parallel import add_scheduler_argument

    add_scheduler_argument(parser)
    parser.add_argument("--styles", type=int, nargs="+", metavar="K",
                        help="only these styles (0..8); the trial counts keep the default proportions")
    parser.add_argument("--nominals", help="nominals file (default: the shipped data/nominals.json)")
    parser.add_argument("--max-attempts", type=int, default=40,
                        help="intents tried per trial before giving the slot up (default: %(default)s)")
    parser.add_argument("--search-nominals", action="store_true",
                        help="run the CMA-ES nominal search instead (forward model, then in the Drake world)")
    parser.add_argument("--generations", type=int, default=60,
                        help="CMA-ES generations per style for --search-nominals (default: %(default)s)")
    parser.add_argument("--drake-generations", type=int, default=8,
                        help="CMA-ES generations of the last search stage, in the Drake world (default: %(default)s)")
    parser.add_argument("--figures", metavar="DIR", help="write figures of the dataset (--data, or the one "
                                                         "just generated, or the shipped one) to DIR")
    parser.add_argument("--data", help="dataset to draw or describe (default: the shipped one)")
    parser.add_argument("--describe", action="store_true", help="print a summary of the dataset")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Runs ``balero demos``; returns the exit status."""
    from balero.demos import dataset, styles

    if args.styles is not None and any(not 0 <= k < styles.N_STYLES for k in args.styles):
        return _fail(f"--styles must be in 0..{styles.N_STYLES - 1}, got {args.styles}")
    if args.jobs < 1:
        return _fail(f"--jobs must be >= 1, got {args.jobs}")
    if args.search_nominals:
        return _search(args)
    data = None
    if args.out:
        if args.n < 1:
            return _fail(f"--n must be >= 1, got {args.n}")
        from balero.demos import generate

        nominals = styles.load_nominals(args.nominals)[0] if args.nominals else None
        config = generate.GeneratorConfig(max_attempts=args.max_attempts)
        data, report = generate.generate(args.n, seed=args.seed, nominals=nominals, jobs=args.jobs,
                                         config=config, progress=not args.no_progress, labels=args.styles,
                                         checkpoint=args.out + ".partial.npz")
        dataset.save(data, args.out)
        print(_format_report(report))
        print(f"wrote {len(data)} trials to {args.out}")
    if args.figures or args.describe:
        if data is None:
            try:
                data = dataset.load(args.data) if args.data else dataset.load_default()
            except (OSError, ValueError) as err:
                return _fail(str(err))
        if args.describe:
            print(data.describe())
        if args.figures:
            from balero.demos import figures

            for path in figures.write_figures(data, args.figures):
                print(f"wrote {path}")
    if not (args.out or args.figures or args.describe):
        return _fail("nothing to do: give --out (generate), --search-nominals, --figures or --describe")
    return 0


def _search(args) -> int:
    from balero.demos import search, styles

    out = args.out or styles.nominals_path()
    labels = args.styles if args.styles is not None else list(range(styles.N_STYLES))
    nominals, info = search.search_all(labels, generations=args.generations, seed=args.seed, jobs=args.jobs,
                                       progress=not args.no_progress, drake_generations=args.drake_generations)
    if len(labels) < styles.N_STYLES:
        try:
            old, old_info = styles.load_nominals(out)
        except ValueError:
            old, old_info = styles.load_nominals()
        nominals, info = search.merge_searched(old, old_info, nominals, info)
    styles.save_nominals(nominals, out, info)
    print(json.dumps(info["scores"], indent=1))
    print(f"wrote {out}")
    return 0


def _format_report(report: dict) -> str:
    lines = [f"{'style':<30s} {'slots':>5s} {'accepted':>8s} {'intents':>7s} {'rate':>6s} {'drake':>6s} "
             f"{'s/acc':>6s}"]
    for name, v in report["per_style"].items():
        lines.append(f"{name:<30s} {v['slots']:5d} {v['accepted']:8d} {v['intents']:7d} "
                     f"{v['acceptance_rate']:6.2f} {v['drake_acceptance_rate']:6.2f} "
                     f"{v['seconds_per_accepted']:6.1f}")
    lines.append(f"accepted {report['accepted']}/{report['slots']} in {report['wall_seconds']:.0f} s wall "
                 f"with {report['jobs']} jobs: {report['wall_seconds_per_accepted']:.1f} s wall and "
                 f"{report['worker_seconds_per_accepted']:.1f} worker-s per accepted trial")
    return "\n".join(lines)


def _fail(message: str) -> int:
    print(f"balero demos: error: {message}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    from balero.parallel import scheduler

    parser = argparse.ArgumentParser(prog="balero demos")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        with scheduler(args.scheduler):  # run through balero's own CLI, balero.cli.main opens it
            return run(args)
    except ValueError as err:
        return _fail(str(err))


if __name__ == "__main__":
    sys.exit(main())
