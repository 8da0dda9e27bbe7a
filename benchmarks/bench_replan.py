"""Speed of the re-planning diagram: real-time factor against the same diagram without the re-planner, and the
cost of each update against its period.

Run: ``python benchmarks/bench_replan.py LIBRARY [--templates 0 1 2] [--n 2] [--repeats 2] [--sensor noisy]
[--kind paper] [--set FIELD=VALUE ...]``.

For ``--n`` catch-conditioned movements of each template it simulates the same episode (the movement after a
0.5 s hold, then 0.5 s more, no early stop) in two diagrams side by side, round-robin, best of ``--repeats``:
the whole Balero diagram with the movement as a ``TemplateSource`` (what ``simulate_episode`` runs today), and
the same diagram with a ``CatchReplanner`` in its place (plus its ``BallSensor``). It prints the CPU-time
real-time factor of each (simulated s / CPU s), their ratio per movement and over all, and the updates' CPU time
(median, 95th percentile, max) against the re-planner's period. Bars (issue 23): the re-planning diagram >= 1x real
time, and >= 0.5x the diagram without it. ``--kind paper`` runs movements drawn the paper's way instead (they miss
far more, so more updates step), ``--set`` changes the re-planner's settings (``ReplanConfig``).
"""

from __future__ import annotations

import argparse

import numpy as np

from balero.conditioning import TemplateCatchSampler
from balero.library import TemplateLibrary
from balero.replanning import ReplanConfig, add_settings_argument
from balero.sim import BaleroConfig
from balero.sim.ball_sensor import BallSensorConfig
from balero.sim.episode import EpisodeRunner
from balero.sim.replanner import CatchReplanner, PlannedMovement, replan_config_for

LEAD_IN = 0.5
NOISY = BallSensorConfig(position_noise=0.004, velocity_noise=0.05, latency=0.025, frame_rate=100.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("library")
    parser.add_argument("--templates", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--n", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--sensor", choices=["ideal", "noisy"], default="ideal")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kind", choices=["conditioned", "paper"], default="conditioned")
    add_settings_argument(parser)
    args = parser.parse_args()
    settings = dict(args.set)
    library = TemplateLibrary.load(args.library)
    sensor = NOISY if args.sensor == "noisy" else BallSensorConfig.ideal()
    config = BaleroConfig(stop_after_catch=None, ball_sensor=sensor)
    plain = EpisodeRunner(config)
    rows, updates, period = [], [], ReplanConfig().period
    for k in args.templates:
        sampler = TemplateCatchSampler(library.model, k, sample_rate=library.sample_rate)
        seeds = np.random.SeedSequence([args.seed, k]).spawn(args.n)
        found = ([(m.component, m.movement, m.base, m.eps) for m in sampler.sample_many(seeds)]
                 if args.kind == "conditioned" else sampler.paper_draws(seeds))
        replanners = {}
        for i, (component, movement, base, eps) in enumerate(found):
            if component not in replanners:
                replanners[component] = EpisodeRunner(config, replanner=CatchReplanner(
                    sampler.sampler_of(component), replan_config_for(config, **settings)))
            times = LEAD_IN + np.arange(len(movement)) / library.sample_rate
            duration = float(times[-1] + 0.5)
            best_plain, best_replan, result = np.inf, np.inf, None
            try:
                for _ in range(args.repeats):
                    best_plain = min(best_plain, plain.run((times, movement), duration=duration).cpu_time)
                    result = replanners[component].run(PlannedMovement(base, eps, LEAD_IN), seed=i,
                                                       duration=duration)
                    best_replan = min(best_replan, result.cpu_time)
            except ValueError as err:  # refused at the door (joint limits): not an episode
                print(f"T{k} #{i}: {str(err)[:80]}...")
                continue
            seconds = [h["seconds"] for h in replanners[component].replanner.GetPlan(
                replanners[component]._source_context).history]
            updates += seconds
            rows.append((k, i, duration, duration / best_plain, duration / best_replan, result.caught, len(seconds),
                         float(np.max(seconds))))
    print("| template | movement | simulated s | RTF without re-planner | RTF with | ratio | caught | updates | "
          "slowest update ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, i, duration, rtf_plain, rtf_replan, caught, n_updates, slowest in rows:
        print(f"| T{k} | {i} | {duration:.2f} | {rtf_plain:.2f} | {rtf_replan:.2f} | {rtf_replan / rtf_plain:.2f} | "
              f"{'yes' if caught else 'no'} | {n_updates} | {1e3 * slowest:.1f} |")
    total = sum(r[2] for r in rows)
    plain_cpu = sum(r[2] / r[3] for r in rows)
    replan_cpu = sum(r[2] / r[4] for r in rows)
    updates = np.array(updates)
    print(f"\nover {len(rows)} episodes ({total:.1f} simulated s, {args.sensor} sensor): RTF without the re-planner "
          f"{total / plain_cpu:.2f}, with {total / replan_cpu:.2f}, ratio {plain_cpu / replan_cpu:.2f}")
    print(f"updates ({len(updates)}): CPU ms median {1e3 * np.median(updates):.1f}, 95th percentile "
          f"{1e3 * np.percentile(updates, 95):.1f}, max {1e3 * updates.max():.1f}; period {1e3 * period:.0f} ms; "
          f"{np.mean(updates > period):.1%} over the period")


if __name__ == "__main__":
    main()
