"""How balero's learner scales: restarts across Dask workers, and a fit across the number of sequences.

Prints (figures, not a test):

1. **Restarts on 1 against 2 Dask workers.** The same fit (``--restarts`` restarts of one K0 on the shipped 124
   demonstrations, ``mu_refine_iter=0`` so that only the restarts run) on an in-process
   ``distributed.LocalCluster`` of one worker process, then of two (one thread each, through
   ``joblib.parallel_config(backend="dask")``, as ``--scheduler`` does): the wall times, their ratio (the target
   on 2 cores is >= 1.8x), and whether both found the same bounds (they must: tasks carry their seeds).
2. **A fit against the number of sequences.** A short fit (``--max-iter`` VB iterations, H = ``--hidden-dim``,
   one restart from ``--components`` components) on N sequences like the shipped ones (``--sizes``, default
   124 500 2000): the shipped demonstrations, then perturbed and re-timed copies of them (each copy resampled
   to 0.9-1.1 of its duration and given 0.5 % of its columns' spread of white noise). Each fit runs in a fresh
   process, which reports its wall time, its peak RSS (``resource.getrusage``) and the fit's peak traced memory
   (``tracemalloc``); the time and memory per sequence show how they grow.

Usage: ``python benchmarks/bench_scale.py [--sizes 124 500 2000] [--restarts 4] [--hidden-dim 10]
[--max-iter 5] [--components 10] [--skip-workers] [--skip-sizes]``. Needs the ``dask`` extra.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np


def scaled_sequences(n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` sequences like the shipped ones: the 124 themselves first, then perturbed, re-timed copies.

    Args:
        n: number of sequences.
        seed: seeds the copies' time factors and noise.

    Returns:
        n arrays (T_i, 14): 7 angles (rad), 7 velocities (rad/s), at the shipped 200 Hz.
    """
    from balero import demos

    base = [np.asarray(s, float) for s in demos.load_default().sequences]
    rng = np.random.default_rng(seed)
    spread = np.concatenate(base).std(axis=0)  # (14,) per-column scale of the noise
    out = base[:n]
    while len(out) < n:
        s = base[len(out) % len(base)]
        factor = rng.uniform(0.9, 1.1)  # the copy lasts factor times as long, sampled at the same rate
        t_old = np.arange(len(s))
        t_new = np.linspace(0, len(s) - 1, max(4, int(round(len(s) * factor))))
        copy = np.column_stack([np.interp(t_new, t_old, s[:, j]) for j in range(s.shape[1])])
        # velocities are per second: a slower copy moves slower
        copy[:, 7:] /= factor
        out.append(copy + 0.005 * spread * rng.normal(size=copy.shape))
    return out


def _model(args, **overrides):
    from balero.learn import BayesianLGSSMMixture

    settings = dict(n_components=args.components, hidden_dim=args.hidden_dim, max_iter=args.max_iter, n_init=1,
                    random_state=0, verbose=0, mu_refine_iter=0)
    settings.update(overrides)
    return BayesianLGSSMMixture(**settings)


def _warm(sequences, n_workers):
    """A tiny fit on every worker first, so that the timing is the restarts', not the workers' first imports."""
    import warnings

    from balero.learn import BayesianLGSSMMixture

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        BayesianLGSSMMixture(n_components=2, hidden_dim=2, max_iter=1, n_init=2 * n_workers, random_state=0,
                             verbose=0, mu_refine_iter=0).fit(sequences[:10])


def bench_workers(args) -> None:
    import warnings

    import joblib
    from distributed import Client, LocalCluster

    from balero import demos

    sequences = demos.load_default().sequences
    times, bounds = {}, {}
    for n_workers in (1, 2):
        with LocalCluster(n_workers=n_workers, processes=True, threads_per_worker=1,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            model = _model(args, n_init=args.restarts)
            with joblib.parallel_config(backend="dask"), warnings.catch_warnings():
                _warm(sequences, n_workers)
                warnings.simplefilter("ignore")  # a short fit does not converge: it is timed, not judged
                t0 = time.perf_counter()
                model.fit(sequences)
            times[n_workers] = time.perf_counter() - t0
            bounds[n_workers] = [r["lower_bound"] for r in model.restarts_]
            per_restart = [r["seconds"] for r in model.restarts_]
        print(f"  {n_workers} Dask worker{'s' if n_workers > 1 else ' '}: {args.restarts} restarts in "
              f"{times[n_workers]:6.1f} s wall (restarts {min(per_restart):.1f}-{max(per_restart):.1f} s each)")
    print(f"  speed-up 2 workers / 1 worker: {times[1] / times[2]:.2f}x (target >= 1.8x on 2 cores); same bounds: "
          f"{bounds[1] == bounds[2]}")


def _one_fit(args) -> None:
    """In a fresh process: fit on ``args.fit_one`` sequences; print the figures as one JSON line."""
    import tracemalloc
    import warnings

    sequences = scaled_sequences(args.fit_one)
    model = _model(args)
    tracemalloc.start()
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(sequences)
    wall = time.perf_counter() - t0
    traced = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    print(json.dumps({"n": len(sequences), "frames": int(sum(len(s) for s in sequences)), "wall": wall,
                      "rss": rss, "traced": traced, "n_templates": int(model.n_templates_)}))


def bench_sizes(args) -> None:
    print(f"  {'N':>6s} {'frames':>9s} {'wall s':>8s} {'ms/seq':>7s} {'peak RSS MiB':>13s} {'fit traced MiB':>15s} "
          f"{'KiB/seq':>8s}")
    for n in args.sizes:
        cmd = [sys.executable, __file__, "--fit-one", str(n), "--hidden-dim", str(args.hidden_dim),
               "--max-iter", str(args.max_iter), "--components", str(args.components)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=True)
        r = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"  {r['n']:6d} {r['frames']:9d} {r['wall']:8.1f} {1e3 * r['wall'] / r['n']:7.1f} "
              f"{r['rss'] / 2**20:13.0f} {r['traced'] / 2**20:15.0f} {r['traced'] / 2**10 / r['n']:8.0f}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[124, 500, 2000], help="numbers of sequences")
    parser.add_argument("--restarts", type=int, default=4, help="restarts of the 1-vs-2-worker fit")
    parser.add_argument("--hidden-dim", type=int, default=10)
    parser.add_argument("--max-iter", type=int, default=5)
    parser.add_argument("--components", type=int, default=10, help="K0 of every restart")
    parser.add_argument("--skip-workers", action="store_true")
    parser.add_argument("--skip-sizes", action="store_true")
    parser.add_argument("--fit-one", type=int, help=argparse.SUPPRESS)  # the child process of bench_sizes
    args = parser.parse_args(argv)
    if args.fit_one:
        return _one_fit(args)
    print(f"bench_scale: H={args.hidden_dim}, K0={args.components}, max_iter={args.max_iter}, mu_refine_iter=0")
    if not args.skip_workers:
        print("restarts on 1 against 2 Dask workers (LocalCluster, 1 thread each; the shipped 124 sequences):")
        bench_workers(args)
    if not args.skip_sizes:
        print("one fit (one restart, in its own process) against the number of sequences:")
        bench_sizes(args)


if __name__ == "__main__":
    main()
