"""Catch-conditioned searches one at a time vs side by side (``CatchConditionedSampler.sample_many``).

For each chosen template of a saved library, runs ``--n`` searches from the same seeds twice in this process:
one after another (``sample``), then together in batches of ``--together`` (``sample_many``, as ``balero run``
does), and prints both times, their ratio and whether every movement came out identical (it must).

Usage: python benchmarks/bench_conditioning.py LIBRARY [--templates 0 1 2] [--n 10] [--together 5]
(LIBRARY: a saved library, e.g. the ``library/`` of ``balero run --out DIR``.)
"""

import argparse
import time

import numpy as np

from balero.conditioning import CatchConditionedSampler
from balero.library import TemplateLibrary


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("library")
    parser.add_argument("--templates", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--n", type=int, default=10, help="searches per template (the study: 10)")
    parser.add_argument("--together", type=int, default=5, help="searches per batch (the study: 5)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    library = TemplateLibrary.load(args.library)
    total_alone = total_together = 0.0
    print(f"{'template':>8} {'alone s':>8} {'together s':>10} {'ratio':>6} {'rollouts':>9} {'identical':>9}")
    for k in args.templates:
        sampler = CatchConditionedSampler(library.model, k, sample_rate=library.sample_rate)
        seeds = [int(s) for s in np.random.SeedSequence([args.seed, k]).generate_state(args.n)]
        t0 = time.perf_counter()
        alone = [sampler.sample(s) for s in seeds]
        t1 = time.perf_counter()
        together = []
        for i in range(0, args.n, args.together):
            together += sampler.sample_many(seeds[i:i + args.together])
        t2 = time.perf_counter()
        same = all(np.array_equal(a.movement, b.movement) for a, b in zip(alone, together))
        total_alone += t1 - t0
        total_together += t2 - t1
        print(f"{k:>8} {t1 - t0:>8.1f} {t2 - t1:>10.1f} {(t1 - t0) / (t2 - t1):>6.2f} "
              f"{sum(m.rollouts for m in alone):>9} {str(same):>9}", flush=True)
    print(f"all: alone {total_alone:.1f} s, together {total_together:.1f} s, "
          f"{total_alone / total_together:.2f}x faster side by side")


if __name__ == "__main__":
    main()
