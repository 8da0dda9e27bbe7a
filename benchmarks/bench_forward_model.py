"""The ball forward model: the compiled flight vs the step-by-step NumPy reference, side by side.

``balero.ballistics.predict`` steps only the string-and-ball dynamics (compiled with numba) and reads catches,
contacts and miss distances off the whole flight afterwards (compiled too). Its first implementation decided them inside the step loop; it
is kept as the tests' oracle (``tests/demos/forward_model_reference.py``). This prints, for batches of P cup
paths of shipped demonstrations (re-timed and shifted copies, as in the tests), the time per integration step
of each, their ratio, and whether every reported number is identical.

Usage: python benchmarks/bench_forward_model.py [--paths 8 32 160] [--repeats 3]
"""

import argparse
import importlib.util
import pathlib
import sys
import time

import numpy as np

from balero import ballistics as forward_model

ROOT = pathlib.Path(__file__).resolve().parents[1]
DT = 1e-3
FIELDS = ("caught", "entry_time", "entry_offset", "min_distance", "hit_outside", "crossing_offset", "hit_depth")


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, nargs="+", default=[8, 32, 160])
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs each")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT / "tests" / "demos"))
    reference = _load("forward_model_reference", ROOT / "tests" / "demos" / "forward_model_reference.py")
    tests = _load("test_demos_forward_model", ROOT / "tests" / "demos" / "test_demos_forward_model.py")
    pool = tests._varied_paths(n_per_trial=20, n_trials=16)
    print(f"{'paths':>6} {'steps':>6} {'reference us/step':>18} {'compiled us/step':>19} {'ratio':>6} {'identical':>9}")
    for n in args.paths:
        cup = pool[np.arange(n) % len(pool)]
        times = {}
        for name, fn in (("reference", reference.reference_predict), ("compiled", forward_model.predict)):
            best = np.inf
            for _ in range(args.repeats):
                start = time.perf_counter()
                pred = fn(cup, DT)
                best = min(best, time.perf_counter() - start)
            times[name] = (best, pred)
        same = all(np.array_equal(getattr(times["reference"][1], f), getattr(times["compiled"][1], f),
                                  equal_nan=f != "caught" and f != "hit_outside") for f in FIELDS)
        steps = cup.shape[1]
        ref, vec = times["reference"][0], times["compiled"][0]
        print(f"{n:>6} {steps:>6} {ref / steps * 1e6:>18.0f} {vec / steps * 1e6:>19.0f} {ref / vec:>6.2f} "
              f"{str(same):>9}", flush=True)


if __name__ == "__main__":
    main()
