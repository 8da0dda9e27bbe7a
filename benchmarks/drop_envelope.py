"""How high can this arm drop the cup? The vertical envelope of balero.sim's arm against the paper's > 1.2 m.

The paper's drop templates (C4, C5) move the cup down "for more than 1.2 m". balero's presenter and robot are one
7-DoF arm fixed at the shoulder, with a man's link lengths and clinical joint ranges. This samples postures
uniformly within the joint limits, computes the cup frame by forward kinematics (``balero.sim.kinematics``), and
prints the highest and lowest cup height relative to the default start for several bounds on the cup's tilt from
upright. A drop starts with the cup raised (the ball hanging below it, any tilt will do) and ends with the cup
catching near upright, so the largest possible drop is (highest at any tilt) - (lowest near upright). It then
prints the vertical ranges of the shipped drops beside those of the other styles.

Usage: python benchmarks/drop_envelope.py [--samples 2000000] [--seed 0]
"""

import argparse

import numpy as np
from scipy.optimize import minimize

import balero.demos
from balero import sim
from balero.sim.kinematics import cup_poses


def _polish(q_best: np.ndarray, sign: float, bound: float, lower, upper, start_z: float) -> float:
    """The sampled extreme polished by SLSQP within the joint limits and the tilt bound (sign +1: highest)."""
    def height(q):
        return float(cup_poses(q)[0][2] - start_z)

    def upright(q):
        return float(cup_poses(q)[1][2] - np.cos(bound))

    best = height(q_best)
    result = minimize(lambda q: -sign * height(q), q_best, method="SLSQP", bounds=list(zip(lower, upper)),
                      constraints=[{"type": "ineq", "fun": upright}] if bound < np.pi else [])
    if result.success and upright(result.x) >= -1e-6 and np.all(result.x >= lower - 1e-9) \
            and np.all(result.x <= upper + 1e-9):
        best = max(best, height(result.x)) if sign > 0 else min(best, height(result.x))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2_000_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    lower, upper = np.asarray(sim.POSITION_LOWER_LIMITS), np.asarray(sim.POSITION_UPPER_LIMITS)
    start, _ = cup_poses(np.asarray(sim.DEFAULT_Q0))
    highest, lowest, argmax, argmin = {}, {}, {}, {}
    for chunk in range(0, args.samples, 250_000):
        q = lower + (upper - lower) * rng.random((min(250_000, args.samples - chunk), 7))
        position, axis = cup_poses(q)
        z = position[:, 2] - start[2]
        tilt = np.arccos(np.clip(axis[:, 2], -1.0, 1.0))
        for bound in (0.2, 0.4, 0.6, np.pi):
            ok = tilt <= bound
            if not ok.any():
                continue
            i, j = np.argmax(np.where(ok, z, -np.inf)), np.argmin(np.where(ok, z, np.inf))
            if z[i] > highest.get(bound, -np.inf):
                highest[bound], argmax[bound] = z[i], q[i]
            if z[j] < lowest.get(bound, np.inf):
                lowest[bound], argmin[bound] = z[j], q[j]
    for bound in list(highest):
        highest[bound] = _polish(argmax[bound], 1.0, bound, lower, upper, start[2])
        lowest[bound] = _polish(argmin[bound], -1.0, bound, lower, upper, start[2])
    print(f"cup height relative to the default start, {args.samples} postures sampled within the joint limits, "
          "the extremes polished by SLSQP:")
    print(f"{'tilt <= (rad)':>14s} {'highest (m)':>12s} {'lowest (m)':>11s} {'range (m)':>10s}")
    for bound in highest:
        print(f"{bound:14.2f} {highest[bound]:12.3f} {lowest[bound]:11.3f} {highest[bound] - lowest[bound]:10.3f}")
    for catch_tilt in (0.2, 0.4):
        print(f"largest drop, raised at any tilt, caught within {catch_tilt} rad of upright: "
              f"{highest[np.pi] - lowest[catch_tilt]:.3f} m (the paper's drops: > 1.2 m)")
    data = balero.demos.load_default()
    print("\nshipped demonstrations, median vertical cup range per style (m):")
    for k, name in enumerate(data.style_names):
        idx = np.flatnonzero(data.labels == k)
        ranges = [np.ptp(data.cup_paths[i][:, 2]) for i in idx]
        print(f"  {name:<30s} {np.median(ranges):.3f}  (min {np.min(ranges):.3f}, max {np.max(ranges):.3f})")


if __name__ == "__main__":
    main()
