"""What one demonstration costs: forward-model rollouts, inverse kinematics, Drake episodes, a whole trial slot.

Run: ``python benchmarks/bench_demos.py [--slots 3]``. Prints CPU and wall seconds per item, and the ratio of a
forward-model rollout (in a batch of 10, as the catch re-planning uses it) to a Drake episode, measured side by
side in this process. The generation budget (124 trials <= 60 min on 2 cores) follows from these figures and the
acceptance rates printed by ``balero demos``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _timed(fn, repeat=3):
    best_cpu, best_wall, out = np.inf, np.inf, None
    for _ in range(repeat):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    return best_cpu, best_wall, out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--slots", type=int, default=3, help="trial slots of C1 to time end to end")
    args = parser.parse_args()

    from balero import sim
    from balero import ballistics as forward_model
    from balero.demos import generate, styles, variability

    nominals, _ = styles.load_nominals()
    geometry = forward_model.SIM_GEOMETRY
    nominal = nominals[0]
    t = np.arange(0.0, nominal.duration + 0.8, 1e-3)
    paths = np.stack([styles.sample_path(nominal, t)] * 10)
    fm_cpu, fm_wall, _ = _timed(lambda: forward_model.predict(paths, 1e-3, geometry))
    print(f"forward model, batch of 10 rollouts of {t[-1]:.2f} s: {fm_cpu:.3f} s CPU ({fm_cpu / 10 * 1e3:.1f} ms "
          f"per rollout), {fm_wall:.3f} s wall")

    quiet = variability.VariabilityModel(motor_noise=0.0)
    intent = variability.Intent(params=nominal, start_offset=np.zeros(3), posture_offset=np.zeros(7),
                                noise_seed=0, tempo=1.0, gains=np.ones(3))
    generate.plan_commanded(nominal, intent, quiet)  # build the IK plant once
    ik_cpu, ik_wall, (plan, _, _) = _timed(lambda: generate.plan_commanded(nominal, intent, quiet))
    print(f"inverse kinematics of a {generate.EPISODE_LENGTH} s command: {ik_cpu:.3f} s CPU, {ik_wall:.3f} s wall")

    commanded = (plan.times, plan.q)
    sim.simulate_episode(commanded, correction=False)  # build the cached diagram once
    ep_cpu, ep_wall, result = _timed(lambda: sim.simulate_episode(commanded, correction=False))
    print(f"Drake episode (early stop, caught={result.caught}, {result.duration:.2f} s simulated): "
          f"{ep_cpu:.3f} s CPU, {ep_wall:.3f} s wall")
    print(f"ratio: one Drake episode = {ep_cpu / (fm_cpu / 10):.0f} forward-model rollouts (batched)")

    config = generate.GeneratorConfig(geometry=geometry)
    c0, w0 = time.process_time(), time.perf_counter()
    accepted = 0
    for seed in np.random.SeedSequence(2024).spawn(args.slots):
        trial, _ = generate.perform_trial(0, nominal, seed, config)
        accepted += trial is not None
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    print(f"{args.slots} C1 trial slots: {accepted} accepted, {cpu / max(accepted, 1):.1f} s CPU and "
          f"{wall / max(accepted, 1):.1f} s wall per accepted trial")


if __name__ == "__main__":
    main()
